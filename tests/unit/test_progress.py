"""The study's progress report: each run's state from its folders, and the core-hours left."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from phbench.results import catalog, lock, progress, records, scores
from tests.scripts import load_script

TARGET = 20_000  # configs/budget/cpu.yaml


def _summary(folder: Path, wall_s: float, frames: int = TARGET) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    summary = {"status": "complete", "env_frames": frames, "wall_s": wall_s}
    (folder / records.SUMMARY_FILE).write_text(json.dumps(summary))


@pytest.fixture
def roots(tmp_path: Path) -> Iterator[dict[str, Path]]:
    """cpu_study with two scored runs of R2-Dreamer (one score folder without its summary, as
    exported before summaries were copied: the run folder's is read), one of PH-Dreamer, a
    complete DreamerV3 run not yet scored, HRSSM seed 0 checkpointed at 5k frames and HRSSM seed 1
    training before its first checkpoint."""
    runs = tmp_path / "runs" / "cpu_study"
    scored = tmp_path / "scores" / "cpu_study" / "cpu"
    for method, seed, wall_s, summary_in_scores in (
        ("r2dreamer", 0, 4000.0, True),
        ("r2dreamer", 1, 6000.0, False),
        ("ph_dreamer", 0, 2000.0, True),
    ):
        score = progress.run_folder(scored, method, "walker_stand", seed)
        score.mkdir(parents=True)
        (score / scores.SCORE_FILE).write_text("{}")
        _summary(
            score if summary_in_scores else progress.run_folder(runs, method, "walker_stand", seed),
            wall_s,
        )
    _summary(progress.run_folder(runs, "dreamerv3", "walker_stand", 0), 10000.0)
    checkpoint = progress.run_folder(runs, "hrssm", "walker_stand", 0) / records.CHECKPOINT_FILE
    checkpoint.parent.mkdir(parents=True)
    loop_state = {"env_frames": 5000, "updates": 1250, "wall_s": 2500.0}
    torch.save({"state_dict": {}, "callbacks": {records.LOOP_STATE_KEY: loop_state}}, checkpoint)
    # HRSSM seed 1 is training (this process holds its lock) and has no checkpoint yet.
    held = lock.acquire(progress.run_folder(runs, "hrssm", "walker_stand", 1))
    yield {"runs": tmp_path / "runs", "scores": tmp_path / "scores"}
    held.release()


def test_each_run_is_found_in_its_state_with_its_frames_and_training_time(roots) -> None:
    experiment = catalog.experiment("cpu_study")
    grid = {
        (c.method, c.seed): c for c in progress.cells(experiment, roots["runs"], roots["scores"])
    }
    assert len(grid) == 30
    assert grid["r2dreamer", 0] == progress.Cell(
        "r2dreamer", "walker_stand", 0, "scored", TARGET, TARGET, 4000.0
    )
    assert grid["r2dreamer", 1].state == "scored" and grid["r2dreamer", 1].wall_s == 6000.0
    assert grid["dreamerv3", 0].state == "complete" and grid["dreamerv3", 0].wall_s == 10000.0
    assert grid["hrssm", 0] == progress.Cell(
        "hrssm", "walker_stand", 0, "started", 5000, TARGET, 2500.0
    )
    assert grid["hrssm", 1] == progress.Cell(
        "hrssm", "walker_stand", 1, "not started", 0, TARGET, 0.0, training=True
    )
    assert not grid["hrssm", 0].training and not grid["hrssm", 2].training


def test_the_time_left_uses_the_method_then_its_base_then_the_median_rate(roots) -> None:
    experiment = catalog.experiment("cpu_study")
    grid = progress.cells(experiment, roots["runs"], roots["scores"])
    rates = progress.rates(grid)
    # s per frame: R2 (4000 + 6000) / 40k, V3 10000 / 20k, PH 2000 / 20k, HRSSM 2500 / 5k (started)
    assert rates == pytest.approx(
        {"r2dreamer": 0.25, "dreamerv3": 0.5, "ph_dreamer": 0.1, "hrssm": 0.5}
    )
    left = {(c.method, c.seed): progress.seconds_left(c, rates) for c in grid}
    assert left["r2dreamer", 0] == (0.0, "")
    assert left["hrssm", 0] == (pytest.approx(15_000 * 0.5), "hrssm")
    assert left["ph_dreamer_wo_implicit", 2] == (pytest.approx(20_000 * 0.1), "ph_dreamer")
    assert left["dreamer_pro", 0] == (pytest.approx(20_000 * 0.375), "median")  # of .1 .25 .5 .5
    # By hand: R2 s2 5000; V3 s1-2 20000; InfoNCE and DreamerPro 3 x 7500 each; HRSSM s0 7500,
    # s1-2 20000; PH s1-2 4000; 4 variants x 3 seeds x 2000: 125,500 s
    text = progress.render(experiment, grid)
    assert "30 runs: 3 scored, 1 complete, 1 started, 25 not started; 1 training now" in text
    assert "left: 34.9 core-hours" in text


def test_study_status_prints_the_grid_and_trains_nothing(roots, capsys) -> None:
    study = load_script("study")
    argv = ["--status", "--runs-root", str(roots["runs"]), "--scores-dir", str(roots["scores"])]
    assert study.main(argv) == []
    out = capsys.readouterr().out
    assert "left: 34.9 core-hours" in out and "hrssm" in out
    assert not (roots["runs"] / "cpu_study" / "logs").exists()  # no job was started
