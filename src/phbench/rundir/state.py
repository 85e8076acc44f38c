"""Where one run stands: the words `phbench-status`, `reproduce/study.py --status` and
`reproduce/paired.py --status` use for a run folder or a grid cell, and how they are read.

    scored                 its score folder holds score.json (committed, or ready to be)
    complete               its run folder holds summary.json
    checkpointed           its run folder holds a checkpoint: the next start resumes from it
    checkpoint unreadable  its checkpoint cannot be read (phbench-train refuses to resume it)
    no checkpoint          its run folder holds no checkpoint: the next start begins at frame 0
    not started            it has no run folder here

Orthogonal to these, a run not finished may be training now: a live process holds its run.lock
(`lock.holder`), ahead of its checkpoint or before its first.
"""

from __future__ import annotations

import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from phbench.rundir import lock, manifest, records, scores

SCORED = "scored"
COMPLETE = "complete"
CHECKPOINTED = "checkpointed"
CHECKPOINT_UNREADABLE = "checkpoint unreadable"
NO_CHECKPOINT = "no checkpoint"
NOT_STARTED = "not started"
STATES = (SCORED, COMPLETE, CHECKPOINTED, CHECKPOINT_UNREADABLE, NO_CHECKPOINT, NOT_STARTED)
FINISHED = (SCORED, COMPLETE)


@dataclass(frozen=True)
class RunState:
    """One run's state and what its records say of its training so far.

    Attributes:
        state: One of `STATES`.
        frames: Env frames trained: the record's total once finished, the checkpoint's when
            read (`of_run(counters=True)`), else 0.
        wall_s: Seconds of training recorded (0 where unknown).
        holder: The run.lock's contents (pid, host, start) while a live process trains the run,
            else None (always None once finished).
        trained_on: The machine every recorded start trained on (`manifest.trained_on`), None
            where unknown, mixed, or not read.
    """

    state: str
    frames: int = 0
    wall_s: float = 0.0
    holder: dict | None = None
    trained_on: str | None = None

    @property
    def finished(self) -> bool:
        return self.state in FINISHED

    @property
    def training(self) -> bool:
        return self.holder is not None

    def text(self) -> str:
        """The state, and who trains it now: e.g. ``checkpointed, training now (pid 7 on h)``."""
        if self.holder is None:
            return self.state
        return (
            f"{self.state}, training now (pid {self.holder.get('pid', '?')} on "
            f"{self.holder.get('host', '?')})"
        )


def of_run(run_dir: Path, score_dir: Path | None = None, counters: bool = True) -> RunState:
    """The state of the run whose folder is `run_dir` and, where given, whose score folder is
    `score_dir`. With `counters` the checkpoint's frames and training time are read (torch);
    without, a checkpoint counts as readable when it is a torch.save archive, and no torch is
    imported."""
    run_dir = Path(run_dir)
    if score_dir is not None and (Path(score_dir) / scores.SCORE_FILE).exists():
        frames, wall_s = _totals(lambda: scores.read(score_dir).score)
        return RunState(SCORED, frames, wall_s, trained_on=manifest.trained_on(score_dir))
    if records.is_complete(run_dir):
        frames, wall_s = _totals(lambda: records.read_summary(run_dir))
        return RunState(COMPLETE, frames, wall_s, trained_on=manifest.trained_on(run_dir))
    if not run_dir.is_dir():
        return RunState(NOT_STARTED)
    holder = lock.holder(run_dir)
    checkpoint = run_dir / records.CHECKPOINT_FILE
    if not checkpoint.exists():
        return RunState(NO_CHECKPOINT, holder=holder)
    if not counters:
        readable = zipfile.is_zipfile(checkpoint)
        return RunState(CHECKPOINTED if readable else CHECKPOINT_UNREADABLE, holder=holder)
    try:
        loop = records.loop_counters(checkpoint)
    except records.RecordError:
        return RunState(CHECKPOINT_UNREADABLE, holder=holder)
    frames, wall_s = int(loop.get("env_frames", 0)), float(loop.get("wall_s", 0.0))
    return RunState(CHECKPOINTED, frames, wall_s, holder, manifest.trained_on(run_dir))


def _totals(read) -> tuple[int, float]:
    """(env frames, wall_s) of a finished run's record (score.json copies them from
    summary.json); an unreadable one reads as 0 frames of unknown time, which leaves the run out
    of the rates that time estimates are made from."""
    try:
        content = read()
    except records.RecordError:
        content = {}
    return int(content.get("env_frames", 0)), float(content.get("wall_s") or 0.0)


def counts_text(states: Iterable[str], training: int) -> str:
    """``3 scored, 1 checkpointed; 1 training now``: the count of each state present, in
    `STATES` order, then of the runs training now."""
    states = list(states)
    counts = ", ".join(f"{states.count(s)} {s}" for s in STATES if s in states)
    return f"{counts or 'no runs'}; {training} training now"
