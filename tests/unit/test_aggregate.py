"""Compact scores, the selection of what a table is built from, and the report's refusals.

Built on the synthetic fixture runs (tests/fixtures/runs.py); every check is a property of the
numbers or files, not a copy of an expected output.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as scipy_stats

from phbench.metrics import imagination, phase_volume, stats
from phbench.report import artefacts, catalog, progress, render, selection
from phbench.report.figures.alignment import INSET_STEPS, zoom_window
from phbench.report.figures.phase_space import phase_space_figure, project_panels
from phbench.report.selection import SelectionError
from phbench.report.tables import build_table
from phbench.report.tables.cells import MSJ_UNIT
from phbench.report.tables.compute import ALL_METHODS_ROW, UNKNOWN_MACHINE
from phbench.report.tables.energy import ablation_methods
from phbench.rundir import export, records, score_stats, scores
from tests.fixtures import runs as fixture
from tests.scripts import load_script

REPO = Path(__file__).resolve().parents[2]
REFERENCE = REPO / "results" / "reference"
POLICY_RETURNS = REPO / "results" / "trivial_policies"


@pytest.fixture(scope="module")
def scores_root(runs_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("scores")
    export.export_runs(runs_root / fixture.EXPERIMENT, root)
    return root


def _run(runs_root: Path, method: str, task: str, seed: int) -> Path:
    return runs_root / fixture.EXPERIMENT / method / task / f"seed{seed}"


def _script(name: str, *args, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(REPO / "reproduce" / f"{name}.py"), *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


# -- compact scores -----------------------------------------------------------------------------


def test_compact_score_is_small_deterministic_and_keeps_the_numbers(runs_root, tmp_path) -> None:
    run = _run(runs_root, "ph_dreamer", "cheetah_run", 0)
    first = scores.write(export.extract(run), tmp_path / "a")
    second = scores.write(export.extract(run), tmp_path / "b")
    names = sorted(p.name for p in first.iterdir())
    assert names == ["evaluations.csv", "probes.npz", "score.json"]
    assert [(first / n).read_bytes() for n in names] == [(second / n).read_bytes() for n in names]
    assert sum((first / n).stat().st_size for n in names) < 300_000
    back = scores.read(first)
    assert back.score["final_return"] == fixture.final_return("ph_dreamer", "cheetah_run", 0)
    assert back.eval.equals(export.extract(run).eval)
    # The stored low-rank states rebuild the run's h^phys after burn-in, to float16 precision.
    with np.load(run / "probes.npz") as probes:
        full = phase_volume.phase_states(probes, "deter_phys")[: score_stats.MAX_STATES]
    rebuilt = score_stats.stored_states(scores.arrays_of(first), "deter_phys")
    assert rebuilt.shape == full.shape
    kept = back.score["stored_variance"]["deter_phys"]
    assert kept > 0.99 and np.abs(rebuilt - full).max() < 0.05


def test_run_records_beside_a_score_are_exact_and_deterministic(runs_root, tmp_path) -> None:
    """manifest.json and summary.json are byte copies; train.csv.gz holds train.csv's
    behaviour and learning columns (the losses too) with the same rows, and rewriting it changes
    no byte."""
    run = _run(runs_root, "ph_dreamer", "cheetah_run", 0)
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        export.write_run_records(run, tmp_path / name)
    for name in (*scores.RUN_RECORDS, scores.TRAIN_TRACE_FILE):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    for name in scores.RUN_RECORDS:
        assert (tmp_path / "a" / name).read_bytes() == (run / name).read_bytes()
    trace = pd.read_csv(tmp_path / "a" / scores.TRAIN_TRACE_FILE)
    train = pd.read_csv(run / "train.csv")
    assert {"env_frames", "train/ac/imag_reward", "train/loss/dyn"} <= set(trace.columns)
    np.testing.assert_allclose(trace["train/loss/dyn"], train["train/loss/dyn"], rtol=1e-5)
    np.testing.assert_allclose(trace["env_frames"], train["env_frames"])
    np.testing.assert_allclose(
        trace["train/ac/imag_reward"], train["train/ac/imag_reward"], rtol=1e-5
    )


def test_pooled_window_stats_equal_the_pooled_samples() -> None:
    rng = np.random.default_rng(0)
    samples = [rng.normal(5.0, 2.0, size=n) for n in (7, 30, 1)]
    expected = imagination.pooled_mean_std(samples)
    got = score_stats.pooled(score_stats.window_stats(s) for s in samples)
    assert got == pytest.approx(expected)


def test_a_complete_run_writes_its_compact_score_and_incomplete_ones_are_not_exported(
    runs_root, tmp_path
) -> None:
    folder = export.write_in_run(_run(runs_root, "r2dreamer", "walker_walk", 1))
    assert folder == _run(runs_root, "r2dreamer", "walker_walk", 1) / scores.IN_RUN_DIR
    assert scores.read(folder).score["seed"] == 1
    written = export.export_runs(runs_root / fixture.EXPERIMENT, tmp_path)
    names = {str(p.relative_to(tmp_path)) for p in written}
    assert "fixture/smoke/ph_dreamer/walker_walk/seed0" in names
    assert "fixture/smoke/ph_dreamer/walker_walk/seed1" not in names  # no summary.json
    assert "fixture/cpu/hrssm/cheetah_run/seed0" in names
    shutil.rmtree(folder)


def test_convert_script_writes_the_committed_layout(runs_root, tmp_path) -> None:
    run = _run(runs_root, "r2dreamer", "cheetah_run", 0)
    done = _script("scores", run, "--scores-dir", tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "fixture/smoke/r2dreamer/cheetah_run/seed0/score.json").exists()


def test_duplicate_runs_are_refused_naming_both(runs_root, tmp_path) -> None:
    copy = tmp_path / "runs" / fixture.EXPERIMENT
    shutil.copytree(runs_root / fixture.EXPERIMENT, copy)
    twin = copy / "elsewhere" / "seed0"
    shutil.copytree(copy / "r2dreamer" / "cheetah_run" / "seed0", twin)
    with pytest.raises(scores.RecordError, match="same run") as error:
        export.export_runs(copy, tmp_path / "scores")
    assert str(twin) in str(error.value) or str(copy / "r2dreamer") in str(error.value)
    # In the scores layout: a score filed under another seed's folder.
    root = tmp_path / "s2"
    export.export_runs(runs_root / fixture.EXPERIMENT, root)
    base = root / fixture.EXPERIMENT / "smoke" / "r2dreamer" / "cheetah_run"
    shutil.copytree(base / "seed0", base / "seed7")
    with pytest.raises(SelectionError, match="two records of r2dreamer/cheetah_run/seed0") as e:
        selection.load(root, fixture.EXPERIMENT, "smoke")
    assert str(base / "seed0") in str(e.value) and str(base / "seed7") in str(e.value)


def test_runs_of_one_cell_with_different_configs_are_refused(scores_root, tmp_path) -> None:
    root = tmp_path / "scores"
    shutil.copytree(scores_root, root)
    path = (
        root / fixture.EXPERIMENT / "smoke" / "r2dreamer" / "cheetah_run" / "seed1" / "score.json"
    )
    score = json.loads(path.read_text())
    score["config"]["run_name"] = "r2dreamer/cheetah_run/seed1"  # holds the seed: no difference
    path.write_text(json.dumps(score))
    selection.load(root, fixture.EXPERIMENT, "smoke")
    score["config"]["train"]["train_ratio"] = 512
    path.write_text(json.dumps(score))
    with pytest.raises(SelectionError, match=r"differ in config.*train\.train_ratio: 16 -> 512"):
        selection.load(root, fixture.EXPERIMENT, "smoke")


# -- selection ----------------------------------------------------------------------------------


def test_budget_is_inferred_or_refused_naming_the_budgets(scores_root, tmp_path) -> None:
    with pytest.raises(SelectionError, match="several budgets.*cpu, smoke"):
        selection.load(scores_root, fixture.EXPERIMENT)
    with pytest.raises(SelectionError, match="no scores of budget 'paper'.*holds: cpu, smoke"):
        selection.load(scores_root, fixture.EXPERIMENT, "paper")
    only = tmp_path / "scores"
    shutil.copytree(scores_root / fixture.EXPERIMENT / "smoke", only / fixture.EXPERIMENT / "smoke")
    assert selection.load(only, fixture.EXPERIMENT).budget == "smoke"


def test_seeds_filter_what_is_loaded_so_best_of_n_grows_with_n(tmp_path) -> None:
    runs = tmp_path / "runs"
    for seed in range(5):
        fixture._write_run(runs, "r2dreamer", "cheetah_run", seed, "smoke", complete=True)
    chosen = artefacts.collect(fixture.EXPERIMENT, None, None, (0, 1), runs, tmp_path / "scores")
    best = build_table("table1_returns", chosen, ["r2dreamer"], ["cheetah_run"])
    assert best.cell("r2dreamer", "best", "cheetah_run")["value"] == fixture.final_return(
        "r2dreamer", "cheetah_run", 1
    )
    assert best.cell("r2dreamer", "best", "cheetah_run")["n"] == 2
    every = selection.load(tmp_path / "scores", fixture.EXPERIMENT)
    table = build_table("table1_returns", every, ["r2dreamer"], ["cheetah_run"])
    assert table.cell("r2dreamer", "best", "cheetah_run")["value"] == fixture.final_return(
        "r2dreamer", "cheetah_run", 4
    )
    iqm = table.cell("r2dreamer", "iqm", "cheetah_run")
    assert iqm["n"] == 5 and iqm["low"] <= iqm["value"] <= iqm["high"]


def test_table3_normalises_by_r2dreamer_even_when_the_rows_leave_it_out(scores_root) -> None:
    chosen = selection.load(scores_root, fixture.EXPERIMENT, "smoke")
    table = build_table("table3_energy", chosen, ["ph_dreamer"], list(fixture.TASKS))
    assert table.rows == ["ph_dreamer"]
    assert table.cell("ph_dreamer", "ours", "tec_change")["value"] == pytest.approx(-10.0)


def test_a_non_paper_protocol_called_paper_is_not_a_reproduction(tmp_path) -> None:
    runs = tmp_path / "runs"
    for method in ("r2dreamer", "ph_dreamer"):
        for seed in range(5):
            fixture._write_run(runs, method, "cheetah_run", seed, "paper", complete=True)
    chosen = artefacts.collect(fixture.EXPERIMENT, "paper", None, None, runs, tmp_path / "scores")
    data = build_table("table1_returns", chosen, ["r2dreamer", "ph_dreamer"], ["cheetah_run"])
    assert not data.protocol.reproduction
    assert "NOT the paper's protocol" in render.caption(data)
    assert "Reproduction" not in render.caption(data)
    # The same runs under the paper's protocol are called a reproduction.
    for record in chosen.records:
        record.score["protocol"] |= selection.PAPER_PROTOCOL
    assert chosen.protocol().reproduction
    assert "Reproduction under the paper's protocol" in chosen.protocol().verdict()


# -- tables -------------------------------------------------------------------------------------


def test_lpv_that_cannot_be_computed_names_the_run(runs_root, tmp_path) -> None:
    runs = tmp_path / "runs"
    shutil.copytree(runs_root, runs)
    run = _run(runs, "ph_dreamer", "cheetah_run", 1)
    np.savez(run / "probes.npz", deter_phys=np.zeros((12, 1)))  # one unit: 1 component < 2
    chosen = fixture.fixture_selection(runs, tmp_path / "scores")
    entry = chosen.runs("ph_dreamer", "cheetah_run")[1].score["lpv"]["own"]["deter_phys"]
    assert entry["value"] is None and "1 component(s)" in entry["error"]
    data = build_table("table2_phase_volume", chosen, (), list(fixture.TASKS))
    caption = render.caption(data)
    assert "LPV not computable" in caption and "ph_dreamer/cheetah_run/seed1" in caption
    assert data.cell("cheetah_run", "ours", "ph_dreamer")["n"] == 1  # seed 0 only


def test_ablation_rows_come_from_the_method_configs() -> None:
    methods = catalog.experiment("cpu_study").methods
    rows = ablation_methods(methods)
    assert rows[0] == "r2dreamer" and rows[-1] == "ph_dreamer"
    variants = {m for m in catalog.method_ids() if catalog.is_variant_of(m, "ph_dreamer")}
    assert set(rows[1:-1]) == (variants & set(methods)) - {"ph_dreamer"}
    assert "dreamerv3" not in rows
    assert catalog.method_colour("r2dreamer") != catalog.method_colour("ph_dreamer")
    assert len({catalog.method_colour(m) for m in methods}) == len(methods)


def test_committed_tables_regenerate_identically_from_the_committed_scores(tmp_path) -> None:
    """Every grid's results/tables/<experiment>/<budget>/ rebuilt from results/scores alone (and
    the pilot's pilot.csv from them and results/trivial_policies); a paired experiment's tables are
    checked by tests/unit/test_committed_results.py."""
    committed = sorted(
        p
        for p in (REPO / "results" / "tables").glob("*/*")
        if p.is_dir() and any(p.glob("*.csv")) and not catalog.experiment(p.parent.name).paired
    )
    if not committed:
        pytest.skip("no committed tables")
    for folder in committed:
        experiment, budget = folder.parent.name, folder.name
        chosen = selection.load(
            REPO / "results" / "scores", experiment, budget, artefacts.grid_tasks(experiment)
        )
        built = artefacts.build_tables(chosen, reference_dir=REFERENCE, policies_dir=POLICY_RETURNS)
        out = tmp_path / experiment / budget
        artefacts.write_tables(built, out)
        if (folder / "pilot.csv").exists():  # the pilot script's own table, from the scores
            script = load_script("pilot")
            script.write_pilot(
                script.parser().parse_args(
                    ["--experiment", experiment, "--scores-dir", str(REPO / "results" / "scores")]
                    + ["--tables-dir", str(tmp_path), "--policies-dir", str(POLICY_RETURNS)]
                )
            )
        for suffix in render.FORMATS:
            for path in folder.glob(f"*.{suffix}"):
                assert (out / path.name).read_text() == path.read_text(), path


def test_tables_rebuilt_from_scores_alone_equal_those_from_the_runs(runs_root, tmp_path) -> None:
    from_runs = artefacts.collect(
        fixture.EXPERIMENT, "smoke", None, None, runs_root, tmp_path / "s"
    )
    artefacts.write_tables(artefacts.build_tables(from_runs, tasks=fixture.TASKS), tmp_path / "a")
    # A fresh clone: no runs folder, only the scores.
    alone = artefacts.collect(
        fixture.EXPERIMENT, "smoke", None, None, tmp_path / "none", tmp_path / "s"
    )
    artefacts.write_tables(artefacts.build_tables(alone, tasks=fixture.TASKS), tmp_path / "b")
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert len(names) == len(render.FORMATS) * len(artefacts.TABLES)
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_an_emptier_table_never_replaces_a_fuller_one(scores_root, tmp_path) -> None:
    chosen = selection.load(scores_root, fixture.EXPERIMENT, "smoke")
    full = artefacts.build_tables(chosen, ["table1_returns"], fixture.TASKS)
    artefacts.write_tables(full, tmp_path)
    before = (tmp_path / "table1_returns.csv").read_bytes()
    fewer = selection.load(scores_root, fixture.EXPERIMENT, "smoke", seeds=[1])
    fewer.records = [r for r in fewer.records if r.method != "r2dreamer"]
    emptier = artefacts.build_tables(fewer, ["table1_returns"], fixture.TASKS)
    with pytest.raises(artefacts.EmptierTable, match="not replaced"):
        artefacts.write_tables(emptier, tmp_path)
    assert (tmp_path / "table1_returns.csv").read_bytes() == before
    artefacts.write_tables(emptier, tmp_path, force=True)
    assert (tmp_path / "table1_returns.csv").read_bytes() != before


@pytest.mark.parametrize("budget", [None, "paper"])
def test_report_without_records_exits_nonzero_and_writes_nothing(tmp_path, budget) -> None:
    """A fresh clone without scores, or the wrong budget: tables stay byte-identical."""
    tables_dir = tmp_path / "tables" / fixture.EXPERIMENT / "smoke"
    tables_dir.mkdir(parents=True)
    (tables_dir / "table1_returns.csv").write_text("committed\n")
    scores_dir = tmp_path / "scores"
    if budget == "paper":  # scores exist, but of another budget
        fixture._write_run(tmp_path / "runs", "r2dreamer", "cheetah_run", 0, "smoke", True)
        export.export_runs(tmp_path / "runs" / fixture.EXPERIMENT, scores_dir)
        shutil.rmtree(tmp_path / "runs")
    before = {p: p.read_bytes() for p in (tmp_path / "tables").rglob("*") if p.is_file()}
    args = ["--experiment", fixture.EXPERIMENT, "--runs-root", tmp_path / "runs"]
    args += ["--scores-dir", scores_dir, "--tables-dir", tmp_path / "tables"]
    args += ["--figures-dir", tmp_path / "figures"] + (["--budget", budget] if budget else [])
    done = _script("report", *args)
    assert done.returncode == 1
    assert len(done.stderr.strip().splitlines()) == 1 and "nothing written" in done.stderr
    assert str(scores_dir / fixture.EXPERIMENT) in done.stderr
    assert {p: p.read_bytes() for p in (tmp_path / "tables").rglob("*") if p.is_file()} == before
    assert not (tmp_path / "figures").exists()


# -- figures ------------------------------------------------------------------------------------


def test_phase_space_panels_of_one_task_share_one_basis_and_limits(scores_root) -> None:
    chosen = selection.load(scores_root, fixture.EXPERIMENT, "smoke")
    r2 = chosen.runs("r2dreamer", "cheetah_run")[0]
    ph = chosen.runs("ph_dreamer", "cheetah_run")[0]
    panels = {"R2": (r2, "deter_phys"), "PH": (ph, "deter_phys"), "PH x": (ph, "ph_x")}
    projected, bases, limits = project_panels(panels)
    np.testing.assert_array_equal(bases["R2"][1], bases["PH"][1])  # one projection matrix
    np.testing.assert_array_equal(limits["R2"][0], limits["PH"][0])
    np.testing.assert_array_equal(limits["R2"][1], limits["PH"][1])
    # The basis is the PCA of both clouds together: orthonormal, and the projection of each
    # cloud is its centred states times that matrix.
    mean, axes = bases["R2"]
    np.testing.assert_allclose(axes @ axes.T, np.eye(3), atol=1e-9)
    states = score_stats.stored_states(r2.arrays, "deter_phys")
    np.testing.assert_allclose(projected["R2"], (states - mean) @ axes.T)
    assert bases["PH x"][1].shape[1] == 32  # x has its own basis (another space)
    fig = phase_space_figure(panels, "t")
    drawn = [ax for ax in fig.axes if hasattr(ax, "get_zlim")]
    assert drawn[0].get_xlim() == drawn[1].get_xlim() and drawn[0].get_zlim() == drawn[1].get_zlim()
    assert any("LPV = " in t.get_text() for ax in drawn for t in ax.texts)
    assert any(ax.get_ylabel().startswith("agent step") for ax in fig.axes)  # the colour bar


# -- the study ----------------------------------------------------------------------------------


def test_study_trains_only_what_is_not_complete(tmp_path) -> None:
    study = load_script("study")
    experiment = catalog.experiment("cpu_study")
    runs_dir = tmp_path / experiment.experiment_name
    fixture._write_run(tmp_path, "r2dreamer", "walker_stand", 0, "cpu", complete=True)
    fixture._write_run(tmp_path, "r2dreamer", "walker_stand", 1, "cpu", complete=False)
    shutil.move(tmp_path / fixture.EXPERIMENT, runs_dir)
    todo = study.todo(experiment, runs_dir)
    assert ("r2dreamer", "walker_stand", 0) not in todo  # complete: skipped
    assert ("r2dreamer", "walker_stand", 1) in todo  # interrupted: resumed by its command
    grid = len(experiment.methods) * len(experiment.tasks) * len(experiment.seeds)
    assert len(todo) == grid - 1
    # seed by seed: every method's seed 0 before any seed 1, in the experiment's method order
    assert todo[: len(experiment.methods) - 1] == [
        (m, "walker_stand", 0) for m in experiment.methods if m != "r2dreamer"
    ]
    assert [s for _, _, s in todo] == sorted(s for _, _, s in todo)
    # a run with a checkpoint goes first: its training resumes rather than waits
    checkpoint = runs_dir / "hrssm" / "walker_stand" / "seed2" / records.CHECKPOINT_FILE
    checkpoint.parent.mkdir(parents=True)
    checkpoint.write_bytes(b"")
    assert study.todo(experiment, runs_dir)[0] == ("hrssm", "walker_stand", 2)
    args = study.parser().parse_args(["--runs-root", str(tmp_path), "--threads", "1"])
    command = study.command(args, experiment, ("ph_dreamer", "walker_stand", 2))
    assert command[1:6] == [
        "experiment=cpu_study",
        "method=ph_dreamer",
        "env.task=walker_stand",
        "seed=2",
        "torch_threads=1",
    ]
    # One run of the experiment's multirun grid, in the folder that multirun gives it.
    assert command[6:] == [
        "hydra.mode=RUN",
        f"hydra.run.dir={runs_dir.resolve() / 'ph_dreamer' / 'walker_stand' / 'seed2'}",
        f"hydra.sweep.dir={runs_dir.resolve()}",
    ]
    # a fresh clone: no run folders, but the committed scores of a run finished elsewhere
    scored = tmp_path / "scores" / experiment.experiment_name / experiment.budget
    (scored / "ph_dreamer" / "walker_stand" / "seed0").mkdir(parents=True)
    (scored / "ph_dreamer" / "walker_stand" / "seed0" / scores.SCORE_FILE).write_text("{}")
    fresh = study.todo(experiment, tmp_path / "none", tmp_path / "scores")
    assert ("ph_dreamer", "walker_stand", 0) not in fresh and len(fresh) == grid - 1
    narrowed = study.todo(
        experiment, tmp_path / "none", tmp_path / "scores", ["ph_dreamer"], [0, 1]
    )
    assert narrowed == [("ph_dreamer", "walker_stand", 1)]


def test_the_study_fills_its_first_task_before_it_starts_a_second(tmp_path) -> None:
    study = load_script("study")
    experiment = catalog.Experiment("two", "two", ("a", "b"), ("t1", "t2"), (0, 1), "cpu")
    assert study.todo(experiment, tmp_path) == [
        ("a", "t1", 0), ("b", "t1", 0), ("a", "t1", 1), ("b", "t1", 1),
        ("a", "t2", 0), ("b", "t2", 0), ("a", "t2", 1), ("b", "t2", 1),
    ]  # fmt: skip


def test_a_run_the_study_sees_complete_is_committed_whole(runs_root, tmp_path) -> None:
    """What a fresh clone needs of a completed run is written when it ends, not by a later
    `--no-run`: the same folder `export.export_runs` writes."""
    study = load_script("study")
    experiment = catalog.experiment("cpu_study")
    runs = tmp_path / "runs" / experiment.experiment_name / "r2dreamer" / "walker_stand"
    shutil.copytree(_run(runs_root, "r2dreamer", "walker_walk", 0), runs / "seed0")
    args = study.parser().parse_args(
        ["--runs-root", str(tmp_path / "runs"), "--scores-dir", str(tmp_path / "scores")]
    )
    job = ("r2dreamer", "walker_stand", 0)
    assert study.ended(args, experiment, job, 0, stopping=False)
    exported = export.export_runs(tmp_path / "runs" / experiment.experiment_name, tmp_path / "b")
    written = tmp_path / "scores" / exported[0].relative_to(tmp_path / "b")
    assert sorted(p.name for p in written.iterdir()) == sorted(
        p.name for p in exported[0].iterdir()
    )
    assert {"manifest.json", "summary.json", scores.TRAIN_TRACE_FILE} <= {
        p.name for p in written.iterdir()
    }


OUTPUTS = ("runs", "scores", "tables", "figures")

# A stand-in for phbench-train: marks that it started, then waits; SIGTERM makes it mark that and
# exit as a checkpointed run does.
WAIT_FOR_TERM = """
import signal, sys, time
from pathlib import Path

folder = Path(sys.argv[1])

def stopped(signum, frame):
    (folder / "termed").write_text("")
    sys.exit(143)

signal.signal(signal.SIGTERM, stopped)
(folder / "started").write_text("")
time.sleep(120)
"""


def waiting_jobs(jobs: Path):
    """A `study.command` whose jobs are WAIT_FOR_TERM stand-ins, one folder each under `jobs`."""

    def command(args, experiment, job):
        folder = jobs / f"{job[0]}_seed{job[2]}"
        folder.mkdir(parents=True)
        return [sys.executable, "-c", WAIT_FOR_TERM, str(folder)]

    return command


def test_study_passes_sigterm_to_its_runs_and_starts_no_more(tmp_path, monkeypatch) -> None:
    study = load_script("study")

    monkeypatch.setattr(study, "command", waiting_jobs(tmp_path / "jobs"))
    args = study.parser().parse_args(
        [f"--{kind}-{'root' if kind == 'runs' else 'dir'}={tmp_path / kind}" for kind in OUTPUTS]
    )

    late = []

    def term_once_both_started() -> None:
        deadline = time.monotonic() + 60
        while len(list((tmp_path / "jobs").glob("*/started"))) < 2:
            if time.monotonic() > deadline:  # stop the study anyway; the test fails below
                late.append(True)
                break
            time.sleep(0.1)
        os.kill(os.getpid(), signal.SIGTERM)

    before = signal.getsignal(signal.SIGTERM)
    sender = threading.Thread(target=term_once_both_started)
    sender.start()
    with pytest.raises(SystemExit) as stopped:
        study.run(args)  # two jobs at once; the third of the grid never starts
    sender.join()
    assert not late, "the study did not start two jobs within 60 s"
    assert stopped.value.code == records.STOPPED_EXIT
    jobs = sorted(p.name for p in (tmp_path / "jobs").iterdir())
    assert len(jobs) == 2  # the study's first two jobs, and no other
    assert all((tmp_path / "jobs" / job / "termed").exists() for job in jobs)
    assert signal.getsignal(signal.SIGTERM) == before  # the handler is the study's only
    assert not any((tmp_path / kind).exists() for kind in OUTPUTS[1:])  # nothing written


def test_study_hours_stops_its_runs_as_sigterm_does(tmp_path, monkeypatch, capsys) -> None:
    study = load_script("study")

    monkeypatch.setattr(study, "command", waiting_jobs(tmp_path / "jobs"))
    outputs = [f"--{k}-{'root' if k == 'runs' else 'dir'}={tmp_path / k}" for k in OUTPUTS]
    args = study.parser().parse_args([*outputs, "--hours", "0.0002"])  # 0.72 s
    start = time.monotonic()
    with pytest.raises(SystemExit) as stopped:
        study.run(args)
    assert stopped.value.code == records.STOPPED_EXIT
    assert time.monotonic() - start < 60  # not the stand-ins' 120 s: they were stopped
    jobs = sorted((tmp_path / "jobs").iterdir())
    assert len(jobs) == 2 and all((job / "termed").exists() for job in jobs)
    err = capsys.readouterr().err
    assert "stopped by --hours 0.0002; the same command resumes" in err
    assert not any((tmp_path / kind).exists() for kind in OUTPUTS[1:])  # nothing written
    for bad in ("0", "-1", "soon", "nan"):
        with pytest.raises(SystemExit) as refused:
            study.parser().parse_args(["--hours", bad])
        assert refused.value.code == 2
        assert "--hours must be a positive number" in capsys.readouterr().err


def test_the_next_job_is_the_longest_that_fits_in_the_time_left() -> None:
    study = load_script("study")
    needs = {"a": 7200.0, "b": float("nan"), "d": 100.0, "c": 3000.0, "e": 3000.0}
    queue = ["a", "b", "d", "c", "e"]
    # a is too long, b of unknown length; c and e are the longest that fit, c comes first.
    assert study.next_job(queue, 3600.0, needs) == "c"
    assert queue == ["a", "b", "d", "e"]
    assert study.next_job(queue, 3000.0, needs) == "e"  # ending exactly at the deadline fits
    assert study.next_job(queue, 50.0, needs) is None and queue == ["a", "b", "d"]
    assert study.next_job(queue, None, needs) == "a"  # no deadline: the queue's order
    assert study.next_job(["b"], 1e9, needs) is None  # nan never fits
    assert study.next_job([], None, needs) is None


def test_study_fit_starts_only_the_runs_that_end_before_its_deadline(
    tmp_path, monkeypatch, capsys
) -> None:
    study = load_script("study")
    monkeypatch.setattr(study, "command", waiting_jobs(tmp_path / "jobs"))
    outputs = [f"--{k}-{'root' if k == 'runs' else 'dir'}={tmp_path / k}" for k in OUTPUTS]
    experiment = catalog.experiment("cpu_study")
    grid = progress.grid(experiment)
    # The grid's third run is the only one estimated to end within 0.72 s, once the time for a
    # diagnosis is left out; the others are named though the deadline stops the study.
    needs = {job: (0.0 if job == grid[2] else 3600.0) for job in grid}
    monkeypatch.setattr(study, "estimates", lambda args, experiment: needs)
    monkeypatch.setattr(study, "DIAGNOSE_S", 0.0)
    args = study.parser().parse_args([*outputs, "--hours", "0.0002", "--fit"])
    with pytest.raises(SystemExit) as stopped:
        study.run(args)  # the one run outlives its estimate: the deadline stops it
    assert stopped.value.code == records.STOPPED_EXIT
    assert [p.name for p in (tmp_path / "jobs").iterdir()] == [f"{grid[2][0]}_seed{grid[2][2]}"]
    out = capsys.readouterr().out
    assert "1.00 h of training left" not in out  # no run of 1 h was started
    assert "r2dreamer_walker_stand_seed0 (1.00), dreamerv3_walker_stand_seed0 (1.00)," in out
    assert f"{study.job_name(grid[2])} (" not in out.split("--fit: not started")[1]

    # A run that fits only without its diagnosis does not start.
    shutil.rmtree(tmp_path / "jobs")
    monkeypatch.setattr(study, "DIAGNOSE_S", 3600.0)
    with pytest.raises(SystemExit):
        study.run(study.parser().parse_args([*outputs, "--hours", "0.5", "--fit"]))
    assert not (tmp_path / "jobs").exists()
    capsys.readouterr()

    # With no rate recorded anywhere (fresh roots) no run has a known length: none starts, each
    # is named, and the artefacts are written from what is committed (nothing: one clear line).
    args = study.parser().parse_args([*outputs, "--hours", "1", "--fit"])
    monkeypatch.undo()
    monkeypatch.setattr(study, "command", waiting_jobs(tmp_path / "jobs"))
    with pytest.raises(SystemExit) as nothing:
        study.run(args)
    assert nothing.value.code == 1 and not (tmp_path / "jobs").exists()
    out = capsys.readouterr().out
    assert (
        "study.py: --fit: not started, not known to end (with its diagnosis) within --hours 1"
        in out
    )
    assert "rate): r2dreamer_walker_stand_seed0 (?), dreamerv3_walker_stand_seed0 (?)," in out
    assert out.count(" (?)") == len(grid)

    with pytest.raises(SystemExit) as refused:
        study.run(study.parser().parse_args([*outputs, "--fit"]))
    assert refused.value.code == "study.py: --fit needs --hours (the time the runs must end in)"
    for bad in ("0", "-2", "two"):
        with pytest.raises(SystemExit) as refused:
            study.parser().parse_args(["--jobs", bad])
        assert refused.value.code == 2
        assert "--jobs must be a positive whole number" in capsys.readouterr().err


def test_a_run_that_exits_143_unasked_is_a_failed_run(tmp_path, monkeypatch) -> None:
    """Only a study that is stopping takes exit 143 for a checkpointed stop; otherwise the study
    would write tables without that run and exit 0."""
    study = load_script("study")
    monkeypatch.setattr(study, "command", lambda *a: [sys.executable, "-c", "exit(143)"])
    args = study.parser().parse_args(
        [f"--{kind}-{'root' if kind == 'runs' else 'dir'}={tmp_path / kind}" for kind in OUTPUTS]
        + ["--methods", "r2dreamer", "--seeds", "0"]
    )
    failed = study.train(args, catalog.experiment("cpu_study"))
    assert failed == ["r2dreamer/walker_stand/seed0"]


def test_a_completed_run_rewrites_the_tables_before_the_study_ends(tmp_path, monkeypatch) -> None:
    """A study stopped after a run completed skips its final write; the tables it leaves hold
    that run all the same, since train() rewrites them once the run's scores are written."""
    study = load_script("study")
    runs = tmp_path / "runs"
    fixture._write_run(runs, "r2dreamer", "walker_stand", 0, "cpu", complete=True)
    shutil.move(runs / fixture.EXPERIMENT, runs / "cpu_study")
    # As if its training had just ended: the job is queued and its command exits 0.
    monkeypatch.setattr(study, "todo", lambda *args: [("r2dreamer", "walker_stand", 0)])
    monkeypatch.setattr(study, "command", lambda *a: [sys.executable, "-c", "pass"])
    args = study.parser().parse_args(
        [f"--{kind}-{'root' if kind == 'runs' else 'dir'}={tmp_path / kind}" for kind in OUTPUTS]
        + ["--methods", "r2dreamer", "--seeds", "0", "--no-diagnose"]
    )
    assert not (tmp_path / "tables").exists()
    assert study.train(args, catalog.experiment("cpu_study")) == []
    returns = (tmp_path / "tables" / "cpu_study" / "cpu" / "table1_returns.csv").read_text()
    assert artefacts.filled_cells(returns) > 0  # R2-Dreamer's cell, from the scores just written
    assert (tmp_path / "figures" / "cpu_study" / "cpu" / "learning_curves.png").exists()


def test_study_no_run_writes_every_table_and_figure_of_the_study(tmp_path) -> None:
    runs = tmp_path / "runs"
    for method in ("r2dreamer", "ph_dreamer"):
        for seed in range(3):
            fixture._write_run(runs, method, "walker_stand", seed, "cpu", complete=True)
    shutil.move(runs / fixture.EXPERIMENT, runs / "cpu_study")
    roots = {name: tmp_path / name for name in ("scores", "tables", "figures")}
    argv = ["--no-run", "--runs-root", str(runs)]
    argv += ["--scores-dir", str(roots["scores"]), "--tables-dir", str(roots["tables"])]
    argv += ["--figures-dir", str(roots["figures"])]
    load_script("study").main(argv)
    out = roots["tables"] / "cpu_study" / "cpu"
    assert sorted(p.stem for p in out.glob("*.csv")) == sorted(artefacts.TABLES)
    returns = (out / "table1_returns.csv").read_text()
    # Every method of the study is a row (from its config); those without runs show --.
    for method in catalog.experiment("cpu_study").methods:
        assert f"\n{method},{catalog.display_name(method)}," in returns
    assert "3 seed(s) per cell (budget 'cpu')" in returns and "NOT the paper's protocol" in returns
    assert "paper: best of seeds,972.2" in returns  # the paper's R2-Dreamer Walker-S beside ours
    figures_out = roots["figures"] / "cpu_study" / "cpu"
    assert {p.name for p in figures_out.glob("*.png")} == {
        "learning_curves.png",
        "phase_space_walker_stand.png",
        "energy_alignment.png",
        "energy_vs_return_walker_stand.png",
    }


def test_energy_alignment_table_holds_each_runs_r_and_nrmse(runs_root, scores_root) -> None:
    from phbench.metrics import alignment

    chosen = selection.load(scores_root, fixture.EXPERIMENT, "smoke")
    data = build_table("energy_alignment", chosen, ["r2dreamer", "ph_dreamer"], list(fixture.TASKS))
    assert data.rows == ["ph_dreamer"]  # R2-Dreamer has no energy model
    expected = []
    for task in fixture.TASKS:
        for seed in fixture.SEEDS:
            run = _run(runs_root, "ph_dreamer", task, seed)
            if (run / "summary.json").exists():
                with np.load(run / "probes.npz") as probes:
                    expected.append(alignment.alignment_metrics(probes)["r_next"])
    got = data.cell("ph_dreamer", "ours", "r_next")
    assert got["n"] == len(expected) == 3
    assert got["value"] == pytest.approx(np.mean(expected))


def test_differences_to_r2dreamer_with_welch_cis_and_bootstrap_from_five_seeds(tmp_path) -> None:
    runs = tmp_path / "runs"
    for method in ("r2dreamer", "ph_dreamer"):
        for seed in range(3):
            fixture._write_run(runs, method, "cheetah_run", seed, "smoke", complete=True)
    fixture._write_run(runs, "dreamerv3", "cheetah_run", 0, "smoke", complete=True)
    for seed in range(2):
        fixture._write_run(runs, "hrssm", "cheetah_run", seed, "smoke", complete=True)
    chosen = artefacts.collect(fixture.EXPERIMENT, None, None, None, runs, tmp_path / "scores")
    methods = ["r2dreamer", "ph_dreamer", "dreamerv3", "hrssm"]
    data = build_table("differences", chosen, methods, ["cheetah_run"])
    assert data.rows == ["ph_dreamer", "dreamerv3", "hrssm"]
    assert data.stats == ["welch"]  # 3 seeds: no bootstrap sub-row
    finals = {
        m: np.array([fixture.final_return(m, "cheetah_run", s) for s in range(3)])
        for m in ("ph_dreamer", "r2dreamer")
    }
    gap = finals["ph_dreamer"].mean() - finals["r2dreamer"].mean()
    welch = data.cell("ph_dreamer", "welch", "return")
    expected = stats.welch_difference_ci([finals["ph_dreamer"]], [finals["r2dreamer"]])
    assert welch["value"] == pytest.approx(gap)
    assert (welch["low"], welch["high"]) == pytest.approx(expected)
    assert data.cell("ph_dreamer", "welch", "tec_work")["value"] < 0  # 0.9 x R2's energy
    # MSJ in millions, as in the runs table.
    msj = data.cell("ph_dreamer", "welch", "msj")["value"]
    last = {
        m: np.mean(
            [
                r.eval[r.eval["env_frames"] == r.eval["env_frames"].max()]["msj"].mean()
                for r in chosen.runs(m, "cheetah_run")
            ]
        )
        for m in ("ph_dreamer", "r2dreamer")
    }
    assert msj == pytest.approx((last["ph_dreamer"] - last["r2dreamer"]) / 1e6)
    text = render.to_csv(data)
    assert "MSJ (1e6)" in text and "bootstrap" not in text.split("\n", 2)[2]
    for method, count in (("dreamerv3", 1), ("hrssm", 2)):  # too few seeds: the count instead
        few = data.cell(method, "welch", "return")
        assert few["n"] == count and np.isnan(few["low"]) and np.isnan(few["high"])
        assert f"(n={count})" in text
    # Three seeds: Table 1 shows the mean's t interval and no IQM.
    returns = build_table("table1_returns", chosen, ["r2dreamer", "dreamerv3"], ["cheetah_run"])
    assert "iqm" not in returns.stats and "IQM" in render.caption(returns)
    t = returns.cell("r2dreamer", "t", "cheetah_run")
    assert (t["low"], t["high"]) == pytest.approx(stats.t_interval(finals["r2dreamer"]))
    # Five seeds a side: the IQM and the (exact: 5^5 resamples) bootstrap appear.
    for method in ("r2dreamer", "ph_dreamer"):
        for seed in range(3, 5):
            fixture._write_run(runs, method, "cheetah_run", seed, "smoke", complete=True)
    chosen = artefacts.collect(fixture.EXPERIMENT, None, None, None, runs, tmp_path / "scores")
    five = build_table("differences", chosen, ["r2dreamer", "ph_dreamer"], ["cheetah_run"])
    assert five.stats == ["welch", "bootstrap"]
    seeds5 = {
        m: np.array([fixture.final_return(m, "cheetah_run", s) for s in range(5)])
        for m in ("ph_dreamer", "r2dreamer")
    }
    boot = five.cell("ph_dreamer", "bootstrap", "return")
    expected = stats.bootstrap_difference_ci([seeds5["ph_dreamer"]], [seeds5["r2dreamer"]])
    assert (boot["low"], boot["high"]) == pytest.approx(expected)
    returns = build_table("table1_returns", chosen, ["r2dreamer", "ph_dreamer"], ["cheetah_run"])
    iqm = returns.cell("r2dreamer", "iqm", "cheetah_run")
    assert "iqm" in returns.stats and iqm["value"] == pytest.approx(
        stats.iqm(seeds5["r2dreamer"][:, None])
    )


def _baseline_frame(episodes: dict[tuple[str, str], list[float]]) -> pd.DataFrame:
    """A `trivial_policies.load_returns` frame from {(task, policy): returns}."""
    rows = [
        (task, policy, episode, value)
        for (task, policy), values in episodes.items()
        for episode, value in enumerate(values)
    ]
    return pd.DataFrame(rows, columns=["task", "policy", "episode", "return"])


def test_versus_baselines_is_a_welch_interval_of_seeds_against_episodes(tmp_path) -> None:
    runs = tmp_path / "runs"
    tasks = ["cheetah_run", "walker_walk"]
    for task in tasks:
        for seed in range(3):
            fixture._write_run(runs, "r2dreamer", task, seed, "smoke", complete=True)
    fixture._write_run(runs, "dreamerv3", "cheetah_run", 0, "smoke", complete=True)
    chosen = artefacts.collect(fixture.EXPERIMENT, None, None, None, runs, tmp_path / "scores")
    episodes = {  # no zero-action episodes on walker_walk
        ("cheetah_run", "random"): [1.0, 3.0, 8.0, 4.0],
        ("cheetah_run", "zero"): [0.0, 2.0],
        ("walker_walk", "random"): [40.0, 50.0, 45.0],
    }
    data = build_table(
        "versus_baselines",
        chosen,
        ["r2dreamer", "dreamerv3"],
        tasks,
        policy_returns=_baseline_frame(episodes),
    )
    finals = {
        t: np.array([fixture.final_return("r2dreamer", t, s) for s in range(3)]) for t in tasks
    }
    theirs = {key: np.array(values) for key, values in episodes.items()}
    mean = data.cell("r2dreamer", "mean", "cheetah_run")
    assert mean["value"] == pytest.approx(finals["cheetah_run"].mean())
    assert mean["std"] == pytest.approx(finals["cheetah_run"].std(ddof=1))
    # Per task: scipy's Welch two-sample t interval of the seeds against the episodes.
    for policy in ("random", "zero"):
        got = data.cell("r2dreamer", policy, "cheetah_run")
        base = theirs[("cheetah_run", policy)]
        assert got["value"] == pytest.approx(finals["cheetah_run"].mean() - base.mean())
        welch = scipy_stats.ttest_ind(finals["cheetah_run"], base, equal_var=False)
        interval = welch.confidence_interval(0.95)
        assert (got["low"], got["high"]) == pytest.approx((interval.low, interval.high))
    # Avg: the mean of the task differences, Var = sum_t (s_a^2/n_a + s_b^2/n_b) / T^2 with
    # Welch-Satterthwaite degrees of freedom over the four samples.
    samples = [finals["cheetah_run"], finals["walker_walk"]]
    samples += [theirs[("cheetah_run", "random")], theirs[("walker_walk", "random")]]
    terms = np.array([x.var(ddof=1) / x.size / 4 for x in samples])
    dof = terms.sum() ** 2 / sum(c**2 / (x.size - 1) for c, x in zip(terms, samples, strict=True))
    half = scipy_stats.t.ppf(0.975, dof) * np.sqrt(terms.sum())
    gap = np.mean([samples[0].mean() - samples[2].mean(), samples[1].mean() - samples[3].mean()])
    avg = data.cell("r2dreamer", "random", "avg")
    assert (avg["value"], avg["low"], avg["high"]) == pytest.approx((gap, gap - half, gap + half))
    # No zero-action episodes on walker_walk: n/b there and in the average; the mean stays.
    for column in ("walker_walk", "avg"):
        assert data.cell("r2dreamer", "zero", column)["status"] == "n/b"
    assert data.cell("r2dreamer", "mean", "walker_walk")["status"] == "ok"
    # One seed: the count instead of an interval; no run on a task: missing there and in the
    # average (before n/b), and named.
    few = data.cell("dreamerv3", "random", "cheetah_run")
    assert few["n"] == 1 and np.isnan(few["low"]) and np.isfinite(few["value"])
    for policy in ("random", "zero"):
        for column in ("walker_walk", "avg"):
            assert data.cell("dreamerv3", policy, column)["status"] == "missing"
    assert ("dreamerv3", "walker_walk") in data.missing
    text = render.to_markdown(data)
    assert "(n=1)" in text and "n/b" in text and "trivial_policies.py" in text
    assert "random actions 4.0 ± 2.9 (4 episodes)" in text  # the caption cites the baseline
    assert "single baseline episode" not in text
    # A single baseline episode has no spread: no interval, said in the caption; a non-finite
    # episode makes the difference undefined.
    lone = {("cheetah_run", "random"): [4.0], ("cheetah_run", "zero"): [0.0, float("nan")]}
    data = build_table(
        "versus_baselines",
        chosen,
        ["r2dreamer"],
        ["cheetah_run"],
        policy_returns=_baseline_frame(lone),
    )
    got = data.cell("r2dreamer", "random", "cheetah_run")
    assert got["n"] == 3 and np.isnan(got["low"])
    assert got["value"] == pytest.approx(finals["cheetah_run"].mean() - 4.0)
    assert data.cell("r2dreamer", "zero", "cheetah_run")["status"] == "nan"
    assert "No interval against a single baseline episode: random actions on" in render.caption(
        data
    )


def test_figure3_zoom_is_where_the_energy_moves() -> None:
    energy = np.full(500, 30.0)
    energy[300:320] = np.linspace(30.0, 90.0, 20)  # the only motion of the episode
    first, last = zoom_window(energy)
    assert last - first == INSET_STEPS and first <= 300 and 319 <= last
    assert zoom_window(np.arange(10.0)) == (0, 9)  # shorter than a window: all of it


def test_runs_table_holds_every_run_of_the_grid_and_names_the_untrained(scores_root) -> None:
    chosen = selection.load(scores_root, fixture.EXPERIMENT, "smoke")
    data = build_table(
        "runs",
        chosen,
        list(fixture.METHODS),
        list(fixture.TASKS),
        seeds=(0, 1),
        policy_returns=fixture.POLICY_RETURNS,
    )
    assert data.stats == [f"{t}/seed{s}" for t in fixture.TASKS for s in (0, 1)]
    # Fixture episodes are final_return -+ 5: mean final_return, sample std sqrt(50); the
    # evaluation before the last (500 of 1000 frames) is at half the level.
    level = fixture.final_return("r2dreamer", "cheetah_run", 1)
    final = data.cell("r2dreamer", "cheetah_run/seed1", "final")
    assert final["value"] == pytest.approx(level) and final["std"] == pytest.approx(50**0.5)
    assert data.cell("r2dreamer", "cheetah_run/seed1", "previous")["value"] == pytest.approx(
        level / 2
    )
    # TEC work 60 x energy + seed, heat 40 x energy - seed, MSJ 8 x energy x (1, 1.1) by episode.
    assert data.cell("r2dreamer", "cheetah_run/seed1", "tec_work")["value"] == pytest.approx(61.0)
    assert data.cell("r2dreamer", "cheetah_run/seed1", "tec_heat")["value"] == pytest.approx(39.0)
    msj = data.cell("r2dreamer", "cheetah_run/seed1", "msj")["value"]
    assert msj == pytest.approx(8.4 / MSJ_UNIT)
    # Energy r only where there is an energy model, and then the run's own.
    assert data.cell("r2dreamer", "cheetah_run/seed1", "r_next")["status"] == "n/a"
    ph = next(r for r in chosen.runs("ph_dreamer", "cheetah_run") if r.seed == 0)
    got = data.cell("ph_dreamer", "cheetah_run/seed0", "r_next")["value"]
    assert got == pytest.approx(ph.score["alignment"]["r_next"])
    # Runs that are not complete are --, and the caption names them.
    assert data.cell("ph_dreamer", "walker_walk/seed1", "final")["status"] == "missing"
    assert data.cell("dreamerv3", "walker_walk/seed0", "final")["status"] == "missing"
    text = render.caption(data)
    assert "No complete run: DreamerV3: Walker-W seeds 0, 1; PH-Dreamer: Walker-W seed 1." in text
    baselines = "Baselines on Cheetah-Run: random actions 2.0 ± 1.4 (2 episodes), zero action 0.5"
    assert baselines in text and "Baselines on Walker-W" not in text
    rows = render.markdown_rows(data)
    assert len(rows) == 2 + len(data.rows) * len(data.stats)
    assert rows[2].startswith("| DreamerV3 | Cheetah-Run seed 0 |") and rows[3].startswith("|  |")
    legend = render.footnote(data)
    assert "n/a: does not apply" in legend and "nan:" not in legend  # no undefined r here


def test_runs_table_marks_what_a_run_lacks_apart_from_what_is_undefined(scores_root) -> None:
    chosen = selection.load(scores_root, fixture.EXPERIMENT, "smoke")  # its own copies: edited
    ph = next(r for r in chosen.runs("ph_dreamer", "cheetah_run") if r.seed == 0)
    ph.score["alignment"] = {**ph.score["alignment"], "r_next": None}  # a constant energy's r
    one = next(r for r in chosen.runs("r2dreamer", "cheetah_run") if r.seed == 0)
    one.eval = one.eval[one.eval["env_frames"] == one.eval["env_frames"].max()]
    no_baselines = pd.DataFrame(columns=["task", "policy", "episode", "return"])
    data = build_table(
        "runs",
        chosen,
        ["r2dreamer", "ph_dreamer"],
        ["cheetah_run"],
        seeds=(0,),
        policy_returns=no_baselines,
    )
    assert data.cell("ph_dreamer", "cheetah_run/seed0", "r_next")["status"] == "nan"
    assert data.cell("ph_dreamer", "cheetah_run/seed0", "r_current")["status"] == "ok"
    assert data.cell("r2dreamer", "cheetah_run/seed0", "previous")["status"] == "n/a"
    assert data.cell("r2dreamer", "cheetah_run/seed0", "final")["status"] == "ok"
    legend = render.footnote(data)
    assert "nan: undefined for the run" in legend and "n/a: does not apply" in legend
    assert "Baselines" not in render.caption(data)


def test_the_runs_table_shows_the_seeds_asked_for(scores_root) -> None:
    every = selection.load(scores_root, fixture.EXPERIMENT, "smoke")
    assert artefacts.grid_seeds(every) == fixture.SEEDS  # no grid config: the seeds found
    only = selection.load(scores_root, fixture.EXPERIMENT, "smoke", seeds=[1])
    assert only.seeds == (1,) and artefacts.grid_seeds(only) == (1,)
    [data] = artefacts.build_tables(only, ["runs"], fixture.TASKS, policies_dir=None)
    assert data.stats == ["cheetah_run/seed1", "walker_walk/seed1"]
    assert "seed 0" not in render.to_csv(data)


def test_report_loads_only_the_experiments_grid_tasks(tmp_path, monkeypatch) -> None:
    """Runs of a task outside the experiment's grid (trained before it joins) are exported but
    change no table: with walker_walk (where ph_dreamer has 1 complete seed) outside the grid,
    every cell has 2 seeds."""
    runs = fixture.make_runs(tmp_path / "runs")
    grid = catalog.Experiment(
        "grid", fixture.EXPERIMENT, fixture.METHODS, ("cheetah_run",), fixture.SEEDS, None
    )
    out = {name: tmp_path / name for name in ("scores", "tables", "figures")}
    monkeypatch.setattr(artefacts, "write_figures", lambda *args, **kwargs: [])  # tables only

    def tables_written(found) -> str:
        monkeypatch.setattr(catalog, "experiment_for_folder", lambda name: found)
        artefacts.report(
            fixture.EXPERIMENT, fixture.BUDGET, None, runs, out["scores"], out["tables"],
            out["figures"], None, force=True, policies_dir=None,
        )  # fmt: skip
        folder = out["tables"] / fixture.EXPERIMENT / fixture.BUDGET
        return (folder / "table1_returns.md").read_text() + (folder / "runs.md").read_text()

    assert "1-2 seed(s) per cell" in tables_written(None)  # no grid: every task's scores
    text = tables_written(grid)
    assert "2 seed(s) per cell" in text and "1-2 seed(s)" not in text
    assert "Walker-W" not in text
    exported = out["scores"] / fixture.EXPERIMENT / fixture.BUDGET / "ph_dreamer" / "walker_walk"
    assert exported.is_dir()


def test_compute_table_sums_each_methods_training_hours_per_machine(tmp_path) -> None:
    runs, epyc, xeon = tmp_path / "runs", "cpu (AMD EPYC)", "cpu (Intel Xeon)"
    # (method, task, seed): training hours (None: not recorded), the devices of its starts ([]:
    # a manifest without them) and its torch threads.
    trained = {
        ("r2dreamer", "cheetah_run", 0): (1.0, [f"{epyc}, emulated bf16 kernels", epyc], 1),
        ("r2dreamer", "cheetah_run", 1): (2.0, [epyc], 10),
        ("r2dreamer", "cheetah_run", 2): (4.0, [xeon], 1),
        ("ph_dreamer", "cheetah_run", 0): (3.0, [epyc, xeon], None),  # resumed elsewhere
        ("ph_dreamer", "cheetah_run", 1): (5.0, [], 2),
        ("ph_dreamer", "cheetah_run", 2): (None, [epyc], 1),  # no training time: left out
        ("ph_dreamer", "walker_walk", 0): (7.0, [epyc], 1),  # another task: left out
    }
    for (method, task, seed), (hours, devices, threads) in trained.items():
        run = fixture._write_run(runs, method, task, seed, "smoke", complete=True)
        summary = json.loads((run / "summary.json").read_text())
        summary["wall_s"] = None if hours is None else 3600 * hours
        (run / "summary.json").write_text(json.dumps(summary))
        manifest = {"budget": "smoke", "device": "cpu", "config": {"torch_threads": threads}}
        if devices:
            manifest["segments"] = [{"device": d} for d in devices]
        (run / "manifest.json").write_text(json.dumps(manifest))
    chosen = artefacts.collect(fixture.EXPERIMENT, None, None, None, runs, tmp_path / "scores")
    data = build_table("compute", chosen, ["r2dreamer", "dreamerv3", "ph_dreamer"], ["cheetah_run"])
    everything = ALL_METHODS_ROW
    assert data.rows == ["r2dreamer", "ph_dreamer", everything]  # dreamerv3: no run
    assert data.stats == [epyc, xeon, UNKNOWN_MACHINE]
    pair = (1.5, np.std([1.0, 2.0], ddof=1))
    mixed = (4.0, np.std([3.0, 5.0], ddof=1))
    expected = {
        ("r2dreamer", epyc): (2, *pair, 3.0),
        ("r2dreamer", xeon): (1, 4.0, np.nan, 4.0),
        ("ph_dreamer", UNKNOWN_MACHINE): (2, *mixed, 8.0),
        (everything, epyc): (2, *pair, 3.0),
        (everything, xeon): (1, 4.0, np.nan, 4.0),
        (everything, UNKNOWN_MACHINE): (2, *mixed, 8.0),
    }
    for (row, machine), (count, mean, spread, total) in expected.items():
        assert data.cell(row, machine, "runs")["value"] == count
        hours = data.cell(row, machine, "hours")
        assert hours["value"] == pytest.approx(mean)
        assert hours["std"] == pytest.approx(spread, nan_ok=True)
        assert data.cell(row, machine, "total")["value"] == pytest.approx(total)
    # A method's machines without a run of it are left out, in every format.
    assert data.sub_rows() == [
        ("r2dreamer", epyc),
        ("r2dreamer", xeon),
        ("ph_dreamer", UNKNOWN_MACHINE),
        (everything, epyc),
        (everything, xeon),
        (everything, UNKNOWN_MACHINE),
    ]
    with pytest.raises(KeyError):
        data.cell("ph_dreamer", epyc, "runs")
    text = render.to_markdown(data)
    assert "| R2-Dreamer | cpu (AMD EPYC) | 2 | 1.50 ± 0.71 | 3.0 |" in text
    assert "|  | cpu (Intel Xeon) | 1 | 4.00 | 4.0 |" in text
    assert f"| PH-Dreamer | {UNKNOWN_MACHINE} | 2 | 4.00 ± 1.41 | 8.0 |" in text
    assert not any("--" in line for line in render.markdown_rows(data)[2:])  # after the rule
    csv = pd.read_csv(io.StringIO(render.to_csv(data)), comment="#")
    assert list(csv["id"]) == [row for row, _ in data.sub_rows()]
    assert list(csv["statistic"]) == [machine for _, machine in data.sub_rows()]
    assert render.to_latex(data).count("PH-Dreamer") == 1
    threads = "Torch threads per run: 1 (2 runs), 2 (1 run), 10 (1 run), torch default (1 run)."
    assert threads in text
    assert "1 complete run(s) without a recorded training time are left out." in text


def test_the_summary_row_holds_the_full_tables_numbers(tmp_path) -> None:
    runs = tmp_path / "runs"
    for method in ("r2dreamer", "ph_dreamer"):
        for seed in range(3):
            fixture._write_run(runs, method, "cheetah_run", seed, "smoke", complete=True)
    chosen = artefacts.collect(fixture.EXPERIMENT, None, None, None, runs, tmp_path / "scores")
    methods, tasks = ["r2dreamer", "ph_dreamer"], ["cheetah_run"]
    base = pd.DataFrame(
        {
            "task": "cheetah_run",
            "policy": "random",
            "episode": range(4),
            "return": [1.0, 2.0, 3.0, 4.0],
        }
    )
    summary = build_table("summary", chosen, methods, tasks, policy_returns=base)
    full = build_table("table1_returns", chosen, methods, tasks)
    energy = build_table("table3_energy", chosen, methods, tasks)
    versus = build_table("versus_baselines", chosen, methods, tasks, policy_returns=base)
    for method in methods:
        ours, t = summary.cell(method, "ours", "return"), full.cell(method, "t", "cheetah_run")
        assert [ours[k] for k in ("value", "low", "high")] == pytest.approx(
            [t[k] for k in ("value", "low", "high")]
        )
        vs = versus.cell(method, "random", "cheetah_run")
        assert summary.cell(method, "ours", "vs_random")["low"] == pytest.approx(vs["low"])
        tec = summary.cell(method, "ours", "tec")
        assert tec["value"] == pytest.approx(energy.cell(method, "ours", "tec")["value"])
    assert np.isnan(summary.cell("r2dreamer", "ours", "tec")["low"])  # the normaliser
