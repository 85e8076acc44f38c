"""The study's progress report: each run's state from its folders, the hours of training left."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from phbench.report import catalog, progress
from phbench.rundir import lock, manifest, records, scores
from tests.scripts import load_script

# Real method ids (the variants build on ph_dreamer), two tasks, three seeds, budget cpu.
METHODS = ("r2dreamer", "dreamerv3", "hrssm", "ph_dreamer", "ph_dreamer_wo_implicit")
EXPERIMENT = catalog.Experiment(
    "study", "study", METHODS, ("walker_stand", "cheetah_run"), (0, 1, 2), "cpu"
)
TARGET = catalog.budget_frames("cpu")
WALKER = "walker_stand"


def _write(folder: Path, name: str, content: dict) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(json.dumps(content))


def _checkpoint(run_dir: Path, loop_state: dict) -> None:
    path = run_dir / records.CHECKPOINT_FILE
    path.parent.mkdir(parents=True)
    torch.save({"state_dict": {}, "callbacks": {records.LOOP_STATE_KEY: loop_state}}, path)


@pytest.fixture
def roots(tmp_path: Path) -> Iterator[dict[str, Path]]:
    """On walker_stand: R2-Dreamer seeds 0-1 and PH-Dreamer seed 0 scored (frames and training
    time in score.json), DreamerV3 seed 0 complete but not scored, HRSSM seed 0 checkpointed at
    5k frames, HRSSM seed 1 training before its first checkpoint, HRSSM seed 2's checkpoint
    truncated. Nothing on cheetah_run."""
    runs = tmp_path / "runs" / "study"
    scored = tmp_path / "scores" / "study" / "cpu"
    for method, seed, wall_s in (
        ("r2dreamer", 0, 4000.0),
        ("r2dreamer", 1, 6000.0),
        ("ph_dreamer", 0, 2000.0),
    ):
        folder = records.run_folder(scored, method, WALKER, seed)
        score = {"format": scores.FORMAT, "env_frames": TARGET, "wall_s": wall_s}
        _write(folder, scores.SCORE_FILE, score)
        (folder / scores.EVAL_FILE).write_text(",".join(records.EVAL_COLUMNS) + "\n")
    summary = {"status": "complete", "env_frames": TARGET, "wall_s": 10000.0}
    _write(records.run_folder(runs, "dreamerv3", WALKER, 0), records.SUMMARY_FILE, summary)
    _checkpoint(
        records.run_folder(runs, "hrssm", WALKER, 0), {"env_frames": 5000, "wall_s": 2500.0}
    )
    held = lock.acquire(records.run_folder(runs, "hrssm", WALKER, 1))  # as a trainer would
    truncated = records.run_folder(runs, "hrssm", WALKER, 2) / records.CHECKPOINT_FILE
    truncated.parent.mkdir(parents=True)
    truncated.write_bytes(b"PK\x03\x04")
    yield {"runs": tmp_path / "runs", "scores": tmp_path / "scores"}
    held.release()


def _cells(roots) -> dict[tuple[str, str, int], progress.GridRun]:
    found = progress.grid_runs(EXPERIMENT, roots["runs"], roots["scores"])
    assert [(c.method, c.task, c.seed) for c in found] == progress.grid(EXPERIMENT)
    return {(c.method, c.task, c.seed): c for c in found}


def test_each_run_is_found_in_its_state_with_its_frames_and_training_time(roots) -> None:
    runs = _cells(roots)
    assert len(runs) == 30
    assert runs["r2dreamer", WALKER, 0] == progress.GridRun(
        "r2dreamer", WALKER, 0, "scored", TARGET, TARGET, 4000.0
    )
    assert runs["dreamerv3", WALKER, 0].state == "complete"
    assert runs["dreamerv3", WALKER, 0].wall_s == 10000.0
    assert runs["hrssm", WALKER, 0] == progress.GridRun(
        "hrssm", WALKER, 0, "checkpointed", 5000, TARGET, 2500.0
    )
    assert runs["hrssm", WALKER, 1] == progress.GridRun(
        "hrssm", WALKER, 1, "no checkpoint", 0, TARGET, 0.0, training=True
    )
    assert runs["hrssm", WALKER, 2].state == "checkpoint unreadable"
    assert not runs["hrssm", WALKER, 2].training
    assert runs["r2dreamer", "cheetah_run", 0].state == "not started"


def test_the_time_left_uses_the_method_then_its_base_then_the_median_rate(roots) -> None:
    runs = _cells(roots)
    rates = progress.rates(runs.values())
    # s per frame: R2 (4000 + 6000) / 40k, V3 10000 / 20k, PH 2000 / 20k, HRSSM 2500 / 5k
    expected = {"r2dreamer": 0.25, "dreamerv3": 0.5, "ph_dreamer": 0.1, "hrssm": 0.5}
    assert rates == pytest.approx(expected)
    left = {key: progress.seconds_left(c, rates) for key, c in runs.items()}
    assert left["r2dreamer", WALKER, 0] == (0.0, "")
    assert left["hrssm", WALKER, 0] == (pytest.approx(15_000 * 0.5), "hrssm")
    assert left["ph_dreamer_wo_implicit", "cheetah_run", 2] == (pytest.approx(2000), "ph_dreamer")
    _, source = progress.seconds_left(runs["hrssm", WALKER, 0], {"dreamerv3": 0.1, "r2": 0.4})
    assert source == "median"  # neither HRSSM nor a config it builds on has a rate
    # By hand, walker_stand: R2 s2 5000; V3 s1-2 20000; HRSSM s0 7500, s1-2 20000; PH s1-2
    # 4000; the variant 3 x 2000. cheetah_run: 3 x (5000 + 10000 + 10000 + 2000 + 2000).
    text = progress.status_text(EXPERIMENT, list(runs.values()))
    counts = (
        "3 scored, 1 complete, 1 checkpointed, 1 checkpoint unreadable, 1 no checkpoint, "
        "23 not started"
    )
    assert f"30 runs: {counts}; 1 training now" in text
    assert f"left: {(62_500 + 87_000) / 3600:.1f} h of training" in text


def test_no_rate_at_all_leaves_the_time_unknown(tmp_path) -> None:
    text = progress.status_text(EXPERIMENT, progress.grid_runs(EXPERIMENT, tmp_path, tmp_path))
    assert "left: unknown (no run has trained yet)" in text


def test_study_status_prints_the_grid_and_trains_nothing(roots, capsys, monkeypatch) -> None:
    study = load_script("study")
    monkeypatch.setattr(study.catalog, "experiment", lambda name: EXPERIMENT)
    argv = ["--status", "--runs-root", str(roots["runs"]), "--scores-dir", str(roots["scores"])]
    assert study.main(argv) == []
    out = capsys.readouterr().out
    assert f"left: {(62_500 + 87_000) / 3600:.1f} h" in out and "training" in out
    assert not (roots["runs"] / "study" / "logs").exists()  # no job was started
    budgetless = catalog.Experiment("x", "x", METHODS, (WALKER,), (0,), None)
    monkeypatch.setattr(study.catalog, "experiment", lambda name: budgetless)
    with pytest.raises(SystemExit, match="names no budget of its own"):
        study.main(argv)


def _manifest(folder: Path, devices: list[str], segments: bool = True) -> None:
    content = {"device": devices[-1]}
    if segments:
        content["segments"] = [{"device": device} for device in devices]
    _write(folder, records.MANIFEST_FILE, content)


EPYC = "cpu (AMD EPYC)"


@pytest.mark.parametrize(
    ("devices", "segments", "expected"),
    [
        ([f"{EPYC}, emulated bf16 kernels", EPYC], True, EPYC),  # the kernel note is not a machine
        (["NVIDIA H100 80GB HBM3"], True, "NVIDIA H100 80GB HBM3"),
        ([EPYC, "cpu (Intel Xeon)"], True, None),  # resumed on another machine
        (["cpu"], False, None),  # a manifest from before the processor was named
        ([f"{EPYC}, native bf16 kernels"], False, EPYC),  # older than segments: its device
    ],
)
def test_a_run_is_trained_on_the_processor_every_start_names(
    tmp_path, devices, segments, expected
) -> None:
    _manifest(tmp_path, devices, segments)
    assert manifest.trained_on(tmp_path) == expected
    assert manifest.trained_on(tmp_path / "absent") is None


def test_rates_prefer_runs_trained_on_this_machine(tmp_path) -> None:
    def run(method, state, frames, wall_s, machine) -> progress.GridRun:
        return progress.GridRun(
            method, WALKER, 0, state, frames, TARGET, wall_s, trained_on=machine
        )

    xeon = "cpu (Intel Xeon)"
    quarter = TARGET // 4
    runs = [
        run("r2dreamer", "scored", TARGET, 0.1 * TARGET, xeon),
        run("r2dreamer", "scored", TARGET, 0.3 * TARGET, EPYC),
        run("r2dreamer", "checkpointed", quarter, 0.9 * quarter, EPYC),  # finished here come first
        run("dreamerv3", "scored", TARGET, 0.1 * TARGET, xeon),
        run("dreamerv3", "checkpointed", quarter, 0.3 * quarter, EPYC),
        run("hrssm", "scored", TARGET, 0.1 * TARGET, xeon),
        run("hrssm", "checkpointed", 1000, 1000.0, EPYC),  # under a tenth of its frames: not yet
        run("hrssm", "checkpointed", quarter, 0.7 * quarter, None),  # machine unknown: not here
        run("ph_dreamer", "checkpointed", 1000, 200.0, None),
    ]
    expected = {"r2dreamer": 0.3, "dreamerv3": 0.3, "hrssm": 0.1, "ph_dreamer": 0.2}
    assert progress.rates(runs, EPYC) == pytest.approx(expected)
    anywhere = {"r2dreamer": 0.2, "dreamerv3": 0.1, "hrssm": 0.1, "ph_dreamer": 0.2}
    assert progress.rates(runs) == pytest.approx(anywhere)
    assert "on this machine (cpu (AMD EPYC))" in progress.status_text(EXPERIMENT, runs, EPYC)
    assert "on this machine" not in progress.status_text(EXPERIMENT, runs)


def test_a_cell_reads_its_machine_from_the_folder_its_state_comes_from(tmp_path) -> None:
    runs, scored = tmp_path / "runs", tmp_path / "scores"
    xeon = "cpu (Intel Xeon)"
    # Scored: the score folder's manifest, though the run folder (resumed elsewhere) has one too.
    _write(records.run_folder(scored, "r2dreamer", WALKER, 0), scores.SCORE_FILE, {"a": 1})
    _manifest(records.run_folder(scored, "r2dreamer", WALKER, 0), [EPYC])
    _manifest(records.run_folder(runs, "r2dreamer", WALKER, 0), [EPYC, xeon])
    # Complete but not scored, and checkpointed: their run folder's.
    complete = records.run_folder(runs, "dreamerv3", WALKER, 0)
    _write(complete, records.SUMMARY_FILE, {"status": "complete", "env_frames": TARGET})
    _manifest(complete, [xeon])
    started = records.run_folder(runs, "hrssm", WALKER, 0)
    _checkpoint(started, {"env_frames": 5000, "wall_s": 2500.0})
    _manifest(started, [f"{EPYC}, emulated bf16 kernels"])
    found = {
        (m, seed): progress.grid_run(
            m,
            WALKER,
            seed,
            records.run_folder(runs, m, WALKER, seed),
            records.run_folder(scored, m, WALKER, seed),
            TARGET,
        )
        for m, seed in (("r2dreamer", 0), ("dreamerv3", 0), ("hrssm", 0), ("hrssm", 1))
    }
    assert {key: (c.state, c.trained_on) for key, c in found.items()} == {
        ("r2dreamer", 0): ("scored", EPYC),
        ("dreamerv3", 0): ("complete", xeon),
        ("hrssm", 0): ("checkpointed", EPYC),
        ("hrssm", 1): ("not started", None),
    }
    assert found["r2dreamer", 0].wall_s == 0.0  # a score without a training time: none counted


@pytest.mark.parametrize("kernels", [None, "native", "emulated"])
def test_the_machine_a_manifest_names_is_the_machine_a_run_trains_on(monkeypatch, kernels) -> None:
    from phbench import build, cpu_bf16

    monkeypatch.setattr(cpu_bf16, "cpu_model", lambda: "Vendor CPU, 2 sockets")
    line = build.describe_device("cpu", kernels)
    assert manifest.machine_of(line) == build.machine("cpu") == "cpu (Vendor CPU, 2 sockets)"


def test_study_estimates_for_the_device_its_overrides_name(monkeypatch) -> None:
    from phbench import build

    study = load_script("study")
    monkeypatch.setattr(build, "machine", lambda device: f"machine of {device}")
    args = study.parser().parse_args(["device=cuda", "seed=3", "device=cpu"])
    assert study.this_machine(args) == "machine of cpu"
    monkeypatch.setattr(build.torch.cuda, "is_available", lambda: True)
    assert study.this_machine(study.parser().parse_args([])) == "machine of cuda"
