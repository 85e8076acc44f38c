"""Where an experiment's grid stands, and the compute it still needs.

Each (method, task, seed) run of the grid is in one of the states of `phbench.rundir.state`
(scored, complete, checkpointed, checkpoint unreadable, no checkpoint, not started), and a run
not finished may be training now. `phbench-status` shows the records of the run folders that
exist; this is the grid's view, with the runs that have no folder here (scored elsewhere, or
not started).

The time a run still needs is its frames left times a rate in seconds per env frame: the
method's recorded training time over frames (``wall_s``, summed over every segment of a run) in
this experiment's finished runs, or while none has finished, in its checkpointed runs (the
checkpoint's ``wall_s`` and frames so far), those trained on this machine first (`rates`);
else the rate of the method config it builds on (an ablation's base); else the median of the
methods' rates. The total is in hours of one training job at the thread count the records were
trained with.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from phbench.report import catalog
from phbench.rundir import records, scores, state

STATES = state.STATES


@dataclass(frozen=True)
class GridRun:
    """One run of the grid.

    Attributes:
        method, task, seed: The run.
        state: One of `STATES` (`phbench.rundir.state`).
        frames: Env frames trained: the run's total once finished, the checkpoint's for a
            checkpointed run, 0 otherwise.
        target: Env frames the run trains in all.
        wall_s: Seconds of training recorded so far (0 where nothing is recorded).
        training: A live process holds the run's lock (always False for a finished run).
        trained_on: The machine every recorded start of the run trained on
            (`manifest.trained_on`), None where unknown or mixed.
    """

    method: str
    task: str
    seed: int
    state: str
    frames: int
    target: int
    wall_s: float
    training: bool = False
    trained_on: str | None = None

    @property
    def finished(self) -> bool:
        return self.state in state.FINISHED


def grid(experiment: catalog.Experiment) -> list[tuple[str, str, int]]:
    """(method, task, seed) of every run, task by task, each seed by seed in the experiment's
    method order: the order `reproduce/study.py` trains them in (after resuming checkpointed
    ones)."""
    return [
        (m, t, s) for t in experiment.tasks for s in experiment.seeds for m in experiment.methods
    ]


def grid_run(
    method: str, task: str, seed: int, run_dir: Path, score_dir: Path, target: int
) -> GridRun:
    """The state of one run from its run folder and its score folder (`state.of_run`)."""
    found = state.of_run(run_dir, score_dir)
    return GridRun(
        method,
        task,
        seed,
        found.state,
        found.frames,
        found.frames if found.finished else target,
        found.wall_s,
        found.training,
        found.trained_on,
    )


def grid_runs(experiment: catalog.Experiment, runs_root: Path, scores_root: Path) -> list[GridRun]:
    """Every run of the experiment's grid (`grid` order).

    Raises:
        ValueError: If the experiment names no budget of its own (its target frames are unknown).
    """
    if experiment.budget is None:
        raise ValueError(
            f"experiment {experiment.name} names no budget of its own (no override /budget), so "
            "its runs' frames are unknown"
        )
    target = catalog.budget_frames(experiment.budget)
    runs_dir = Path(runs_root) / experiment.experiment_name
    scored = scores.budget_folder(scores_root, experiment.experiment_name, experiment.budget)
    return [
        grid_run(
            m,
            t,
            s,
            records.run_folder(runs_dir, m, t, s),
            records.run_folder(scored, m, t, s),
            target,
        )
        for m, t, s in grid(experiment)
    ]


# A checkpointed run's rate counts among this machine's once it has trained this share of its frames
# (before, its start-up and first evaluation weigh too much in it).
STARTED_SHARE_HERE = 0.1


def rates(runs: Iterable[GridRun], here: str | None = None) -> dict[str, float]:
    """Seconds per env frame of each method that has trained: its training time over frames in
    the first of these pools that holds a run of it: the finished runs trained on machine
    `here` (this one's, as `manifest.machine_of` names it), its checkpointed runs there past
    `STARTED_SHARE_HERE` of their frames, the finished runs of any machine, the checkpointed ones.
    Machines differ by up to ~2x at the cpu budget (a Xeon's bf16 kernels against an AVX2 EPYC's
    emulated ones), so a rate measured here is preferred to a longer record from elsewhere."""
    runs = list(runs)
    local = [c for c in runs if here is not None and c.trained_on == here]
    pools = (
        [c for c in local if c.finished],
        [
            c
            for c in local
            if c.state == state.CHECKPOINTED and c.frames >= STARTED_SHARE_HERE * c.target
        ],
        [c for c in runs if c.finished],
        [c for c in runs if c.state == state.CHECKPOINTED],
    )
    rate: dict[str, float] = {}
    for pool in pools:
        for method in dict.fromkeys(c.method for c in pool if c.method not in rate):
            trained = [c for c in pool if c.method == method and c.frames > 0 and c.wall_s > 0]
            if trained:
                rate[method] = sum(c.wall_s for c in trained) / sum(c.frames for c in trained)
    return rate


def seconds_left(c: GridRun, method_rates: dict[str, float]) -> tuple[float, str]:
    """Training seconds the run still needs and whose rate gave it: the method's, that of the
    config it builds on (an ablation's base, e.g. "ph_dreamer") or the "median" method's; (0, "")
    for a finished run, (nan, "") when no rate is known at all."""
    if c.finished:
        return 0.0, ""
    left = max(c.target - c.frames, 0)
    for method in (c.method, *catalog.method_parents(c.method)):
        if method in method_rates:
            return left * method_rates[method], method
    if method_rates:
        return left * statistics.median(method_rates.values()), "median"
    return math.nan, ""


def hours_text(seconds: float) -> str:
    """Seconds as hours to 2 decimals; '?' for nan (no rate known)."""
    return "?" if math.isnan(seconds) else f"{seconds / 3600:.2f}"


def status_text(
    experiment: catalog.Experiment, runs: Sequence[GridRun], here: str | None = None
) -> str:
    """The grid as a text table, then the count of each state and the hours of training left;
    rates as `rates` finds them for machine `here`."""
    method_rates = rates(runs, here)
    width = max([len("method"), *(len(c.method) for c in runs)])
    state_width = max([len("state"), *(len(c.state) for c in runs)])
    lines = [
        f"{'method':<{width}}  {'task':<14} seed  {'state':<{state_width}} {'frames':>13}  "
        f"{'trained h':>9}  {'left h':>6}  {'rate of':<{width}}  now"
    ]
    total = 0.0
    for c in runs:
        left, source = seconds_left(c, method_rates)
        total += left
        lines.append(
            f"{c.method:<{width}}  {c.task:<14} {c.seed:>4}  {c.state:<{state_width}} "
            f"{c.frames:>6}/{c.target:<6}  {c.wall_s / 3600:>9.2f}  {hours_text(left):>6}  "
            f"{source:<{width}}  {'training' if c.training else ''}".rstrip()
        )
    counts = state.counts_text((c.state for c in runs), sum(c.training for c in runs))
    known = "" if math.isnan(total) else f"{total / 3600:.1f} h"
    lines += [
        "",
        f"{experiment.name} at budget {experiment.budget}: {len(runs)} runs: {counts}",
        f"left: {known or 'unknown (no run has trained yet)'} of training for one job at a time "
        "(divide by the jobs run at once)",
        "(s per env frame: the recorded training time of the method's finished runs "
        + (
            f"on this machine ({here}), else of its runs checkpointed here past "
            f"{STARTED_SHARE_HERE:.0%} of their frames, else of its finished runs elsewhere, "
            if here
            else ""
        )
        + "else of its checkpointed ones, else its base method's, else the median method's)",
    ]
    return "\n".join(lines)
