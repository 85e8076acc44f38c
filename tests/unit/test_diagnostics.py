"""Diagnostics beside the scores: exported with a run, read back, tabled; the study measures each
run once it completes. (The measurement itself, on a real run: tests/smoke/test_train_cli.py.)"""

from __future__ import annotations

import json
import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from phbench.report import catalog, render, selection
from phbench.report.tables import build_table
from phbench.rundir import export, reading, records, scores
from tests.fixtures import runs as fixture
from tests.scripts import load_script

MEASURED = {
    "format": records.DIAGNOSTICS_FORMAT,
    "checkpoint_frames": 1000,
    "episodes": 4,
    "policy_mean_returns": [10.0, 20.0, 30.0, 60.0],
    "policy_sample_returns": [5.0, 5.0, 5.0, 9.0],
    "action_effects": {"model_spread": 1.0, "rank_rho": None, "real_spread": 4.0,
                       "spread_ratio": 0.25},
    "action_effects_setup": {"horizon": 15, "starts": [10, 30, 50, 70]},
}  # fmt: skip


@pytest.fixture
def measured_runs(runs_root: Path, tmp_path: Path) -> tuple[Path, Path]:
    """(runs, scores): a copy of the fixture runs, where R2-Dreamer cheetah_run seed 1 has
    diagnostics.json, exported into a scores root."""
    runs = tmp_path / "runs"
    shutil.copytree(runs_root / fixture.EXPERIMENT, runs)
    run = records.run_folder(runs, "r2dreamer", "cheetah_run", 1)
    measured = MEASURED | {"summary_sha256": reading.summary_sha256(run)}
    (run / records.DIAGNOSTICS_FILE).write_text(json.dumps(measured))
    export.export_runs(runs, tmp_path / "scores", fixture.EXPERIMENT)
    return runs, tmp_path / "scores"


def test_diagnostics_go_beside_the_score_and_stay_when_exported_again_without(
    measured_runs,
) -> None:
    runs, root = measured_runs
    run = records.run_folder(runs, "r2dreamer", "cheetah_run", 1)
    folder = export.export_run(run, root, fixture.EXPERIMENT)
    measured = reading.read_diagnostics(folder)
    assert measured == MEASURED | {"summary_sha256": reading.summary_sha256(run)}
    (run / records.DIAGNOSTICS_FILE).unlink()  # e.g. the run folder came back from elsewhere
    assert export.export_run(run, root, fixture.EXPERIMENT) == folder
    assert reading.read_diagnostics(folder) == measured
    # The run trained again (another summary.json): the old measurement is not of this run.
    summary = json.loads((run / records.SUMMARY_FILE).read_text())
    (run / records.SUMMARY_FILE).write_text(json.dumps(summary | {"wall_s": 1.0}))
    assert reading.read_diagnostics(folder) == measured  # the score folder's summary is the old
    export.export_run(run, root, fixture.EXPERIMENT)
    assert not (folder / records.DIAGNOSTICS_FILE).exists()
    other = records.run_folder(runs, "r2dreamer", "cheetah_run", 0)
    assert reading.read_diagnostics(export.export_run(other, root, fixture.EXPERIMENT)) is None


def test_unreadable_or_foreign_diagnostics_are_named(tmp_path) -> None:
    (tmp_path / records.DIAGNOSTICS_FILE).write_text("{")
    with pytest.raises(records.RecordError, match="diagnostics.json: unreadable diagnostics"):
        reading.read_diagnostics(tmp_path)
    (tmp_path / records.DIAGNOSTICS_FILE).write_text(json.dumps({"format": 99}))
    with pytest.raises(records.RecordError, match="diagnostics format 99, this code reads 1"):
        reading.read_diagnostics(tmp_path)


def test_the_table_puts_each_measured_run_beside_its_final_return(measured_runs) -> None:
    _, root = measured_runs
    chosen = selection.load(root, fixture.EXPERIMENT, "smoke")
    methods, tasks = list(fixture.METHODS), list(fixture.TASKS)
    data = build_table("diagnostics", chosen, methods, tasks, seeds=(0, 1))
    stat = "cheetah_run/seed1"
    mean = data.cell("r2dreamer", stat, "policy_mean")
    # 10, 20, 30, 60: mean 30, squared deviations 400 + 100 + 0 + 900 over 3.
    assert mean["value"] == pytest.approx(30.0) and mean["n"] == 4
    assert mean["std"] == pytest.approx(np.sqrt(1400 / 3))
    samples = data.cell("r2dreamer", stat, "policy_samples")
    assert samples["value"] == pytest.approx(6.0) and samples["std"] == pytest.approx(2.0)
    assert data.cell("r2dreamer", stat, "spread_ratio")["value"] == pytest.approx(0.25)
    assert data.cell("r2dreamer", stat, "rank_rho")["status"] == "nan"  # stored as null
    final = data.cell("r2dreamer", stat, "final")
    assert final["value"] == pytest.approx(fixture.final_return("r2dreamer", "cheetah_run", 1))
    # A complete run never measured shows its final return and n/m for the rest; a cell of the
    # grid without a complete run is -- throughout.
    assert data.cell("r2dreamer", "cheetah_run/seed0", "final")["status"] == "ok"
    assert data.cell("r2dreamer", "cheetah_run/seed0", "policy_mean")["status"] == "n/m"
    assert data.cell("dreamerv3", "walker_walk/seed0", "policy_mean")["status"] == "missing"
    assert "n/m: not measured" in render.footnote(data)
    complete = len(chosen.records)
    assert f"from the final checkpoint of 1 of the {complete} complete runs" in render.caption(data)
    assert "4 episodes acting with the policy's mean" in render.caption(data)
    assert "from 4 states of one episode, the model's spread of 15-step" in render.caption(data)
    row = next(r for r in render.markdown_rows(data) if "Cheetah-Run seed 1" in r and "30.0" in r)
    assert "30.0 ± 21.6" in row and "6.0 ± 2.0" in row and "0.25" in row


def test_the_study_lists_complete_runs_here_whose_scores_lack_diagnostics(tmp_path) -> None:
    study = load_script("study")
    experiment = catalog.experiment("cpu_study")
    runs = tmp_path / "runs" / experiment.experiment_name
    scored = scores.budget_folder(tmp_path / "scores", experiment.experiment_name, "cpu")
    cases = {  # (method, seed): complete, checkpoint, measured
        ("hrssm", 0): (True, True, False),  # the one to measure
        ("hrssm", 1): (True, False, False),  # its checkpoint is gone
        ("hrssm", 2): (True, True, True),  # measured
        ("r2dreamer", 0): (False, True, False),  # still training
    }
    for (method, seed), (complete, checkpoint, measured) in cases.items():
        run = records.run_folder(runs, method, "walker_stand", seed)
        run.mkdir(parents=True)
        if complete:
            (run / records.SUMMARY_FILE).write_text(json.dumps({"status": "complete"}))
        if checkpoint:
            (run / records.CHECKPOINT_FILE).parent.mkdir()
            (run / records.CHECKPOINT_FILE).write_bytes(b"")
        if measured:
            score = records.run_folder(scored, method, "walker_stand", seed)
            score.mkdir(parents=True)
            shutil.copy(run / records.SUMMARY_FILE, score)
            fingerprint = {"summary_sha256": reading.summary_sha256(run)}
            (score / records.DIAGNOSTICS_FILE).write_text(json.dumps(MEASURED | fingerprint))
    assert study.undiagnosed(experiment, runs, tmp_path / "scores") == [
        ("hrssm", "walker_stand", 0)
    ]
    assert study.undiagnosed(experiment, runs, tmp_path / "scores", ["r2dreamer"]) == []


# A stand-in for phbench-train that completes its run, and one for diagnose.py that marks it.
COMPLETES = """
import json, sys
from pathlib import Path
Path(sys.argv[1]).mkdir(parents=True, exist_ok=True)
(Path(sys.argv[1]) / "summary.json").write_text(json.dumps({"status": "complete"}))
"""
MARKS = """
import sys, time
from pathlib import Path
Path(sys.argv[1]).write_text(str(time.time()))
"""


def test_the_study_measures_each_run_as_it_completes(tmp_path, monkeypatch, capsys) -> None:
    study = load_script("study")
    outputs = {k: tmp_path / k for k in ("runs", "scores", "tables", "figures")}
    args = study.parser().parse_args(
        [f"--{k}-{'root' if k == 'runs' else 'dir'}={v}" for k, v in outputs.items()]
        + ["--methods", "r2dreamer,hrssm", "--seeds", "0", "--jobs", "1"]
    )
    experiment = catalog.experiment("cpu_study")
    runs = outputs["runs"] / experiment.experiment_name
    marks = tmp_path / "marks"
    marks.mkdir()

    def train(args, experiment, job):
        return [sys.executable, "-c", COMPLETES, str(records.run_folder(runs, *job))]

    def measure(args, experiment, job):
        return [sys.executable, "-c", MARKS, str(marks / job[0])]

    monkeypatch.setattr(study, "command", train)
    monkeypatch.setattr(study, "diagnose_command", measure)
    monkeypatch.setattr(study, "ended", lambda *a: True)  # no real records to export
    monkeypatch.setattr(study, "POLL_S", 0.05)
    start = time.monotonic()
    assert study.train(args, experiment) == []
    assert time.monotonic() - start < 60
    out = capsys.readouterr().out
    order = re.findall(r"^start (diagnosing )?(\S+)", out, re.MULTILINE)
    # One job at a time: each run is measured before the next run starts.
    assert order == [
        ("", "r2dreamer_walker_stand_seed0"),
        ("diagnosing ", "r2dreamer_walker_stand_seed0"),
        ("", "hrssm_walker_stand_seed0"),
        ("diagnosing ", "hrssm_walker_stand_seed0"),
    ]
    assert sorted(p.name for p in marks.iterdir()) == ["hrssm", "r2dreamer"]
    assert "diagnosed r2dreamer/walker_stand/seed0" in out

    # --no-diagnose: the runs are trained (here: found complete) and never measured.
    shutil.rmtree(marks)
    marks.mkdir()
    shutil.rmtree(runs)
    args.no_diagnose = True
    assert study.train(args, experiment) == []
    assert not any(marks.iterdir())
