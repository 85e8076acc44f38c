"""Where an experiment's grid stands, and the compute it still needs.

Each (method, task, seed) cell is in one of four states:

    scored        its score folder is in the scores root (committed, or ready to commit)
    complete      its run folder has summary.json, its score folder is not written yet
    started       its run folder has a checkpoint: the next start resumes from that frame
    not started

and, apart from its state, a run may be training now (a live process on this host holds its
lock: it is ahead of its checkpoint, or before its first).

The time a cell still needs is its frames left times a rate in seconds per env frame: the
method's recorded training time over frames (summary.json ``wall_s``, summed over every segment
of the run) in this experiment's finished runs, or while none has finished, in its started runs
(checkpoint ``wall_s`` so far over frames so far); else the rate of the method config it builds
on (an ablation's base); else the median of the methods' rates. Rates are whatever machine
trained the records, one job per core, so the total is in core-hours of those machines.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from phbench.results import catalog, lock, records, scores

STATES = ("scored", "complete", "started", "not started")


@dataclass(frozen=True)
class Cell:
    """One run of the grid.

    Attributes:
        method, task, seed: The run.
        state: One of `STATES`.
        frames: Env frames trained: the run's total once finished, the checkpoint's for a started
            run, 0 otherwise.
        target: Env frames the run trains in all.
        wall_s: Seconds of training recorded so far (0 for a run not started).
        training: A live process on this host holds the run's lock (`lock.training_here`): a
            started run is ahead of its checkpoint, a "not started" one before its first.
    """

    method: str
    task: str
    seed: int
    state: str
    frames: int
    target: int
    wall_s: float
    training: bool = False

    @property
    def finished(self) -> bool:
        return self.state in ("scored", "complete")


def run_folder(root: Path, method: str, task: str, seed: int) -> Path:
    """The folder of one run below a runs or scores root (``<method>/<task>/seed<k>``)."""
    return Path(root) / method / task / f"seed{seed}"


def cell(method: str, task: str, seed: int, run_dir: Path, score_dir: Path, target: int) -> Cell:
    """The state of one run from its run folder and its score folder."""
    scored = (score_dir / scores.SCORE_FILE).exists()
    if scored or records.is_complete(run_dir):
        # A score folder exported before summary.json was copied beside it has none.
        folders = [f for f in (score_dir, run_dir) if (f / records.SUMMARY_FILE).exists()]
        summary = records.read_summary(folders[0]) if folders else {}
        frames = int(summary.get("env_frames", target))
        wall_s = float(summary.get("wall_s", 0.0))
        return Cell(method, task, seed, "scored" if scored else "complete", frames, frames, wall_s)
    training = lock.training_here(run_dir)
    checkpoint = run_dir / records.CHECKPOINT_FILE
    if checkpoint.exists():
        counters = records.loop_counters(checkpoint)
        frames, wall_s = int(counters["env_frames"]), float(counters["wall_s"])
        return Cell(method, task, seed, "started", frames, target, wall_s, training)
    return Cell(method, task, seed, "not started", 0, target, 0.0, training)


def cells(experiment: catalog.Experiment, runs_root: Path, scores_root: Path) -> list[Cell]:
    """Every run of the experiment's grid, task by task, each seed by seed in the experiment's
    method order (the order `reproduce/study.py` trains them in)."""
    target = catalog.budget_frames(experiment.budget)
    runs_dir = Path(runs_root) / experiment.experiment_name
    scored_dir = Path(scores_root) / experiment.experiment_name / experiment.budget
    return [
        cell(m, t, s, run_folder(runs_dir, m, t, s), run_folder(scored_dir, m, t, s), target)
        for t in experiment.tasks
        for s in experiment.seeds
        for m in experiment.methods
    ]


def rates(grid: Sequence[Cell]) -> dict[str, float]:
    """Seconds per env frame of each method that has trained: its finished runs' training time
    over their frames, or while none has finished, that of its started runs so far."""
    rate = {}
    for pool in ([c for c in grid if c.finished], [c for c in grid if c.state == "started"]):
        for method in dict.fromkeys(c.method for c in pool if c.method not in rate):
            trained = [c for c in pool if c.method == method and c.frames > 0 and c.wall_s > 0]
            if trained:
                rate[method] = sum(c.wall_s for c in trained) / sum(c.frames for c in trained)
    return rate


def seconds_left(c: Cell, method_rates: dict[str, float]) -> tuple[float, str]:
    """Training seconds the cell still needs and whose rate gave it: the method's, that of the
    config it builds on (an ablation's base, e.g. "ph_dreamer") or the "median" method's; (0, "")
    for a finished cell, (nan, "") when no rate is known at all."""
    if c.finished:
        return 0.0, ""
    left = c.target - c.frames
    for method in (c.method, *catalog.method_parents(c.method)):
        if method in method_rates:
            return left * method_rates[method], method
    if method_rates:
        return left * statistics.median(method_rates.values()), "median"
    return float("nan"), ""


def render(experiment: catalog.Experiment, grid: Sequence[Cell]) -> str:
    """The grid as a text table, then the count of each state and the core-hours left."""
    method_rates = rates(grid)
    width = max(len(c.method) for c in grid)
    lines = [
        f"{'method':<{width}}  {'task':<14} seed  {'state':<11} {'frames':>13}  "
        f"{'trained h':>9}  {'left h':>6}  {'rate of':<{width}}  now"
    ]
    total = 0.0
    for c in grid:
        left, source = seconds_left(c, method_rates)
        total += left
        lines.append(
            f"{c.method:<{width}}  {c.task:<14} {c.seed:>4}  {c.state:<11} "
            f"{c.frames:>6}/{c.target:<6}  {c.wall_s / 3600:>9.2f}  {left / 3600:>6.2f}  "
            f"{source:<{width}}  {'training' if c.training else ''}".rstrip()
        )
    counts = ", ".join(f"{sum(c.state == s for c in grid)} {s}" for s in STATES)
    counts += f"; {sum(c.training for c in grid)} training now"
    lines += [
        "",
        f"{experiment.name} at budget {experiment.budget}: {len(grid)} runs: {counts}",
        f"left: {total / 3600:.1f} core-hours, one job per core",
        "(s per env frame: the recorded training time of the method's finished runs, else of its "
        "started ones, else its base method's, else the median method's, on whichever machines "
        "trained them)",
    ]
    return "\n".join(lines)
