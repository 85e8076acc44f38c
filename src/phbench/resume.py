"""Where a run starts: its own last checkpoint, a fork parent's kept pair, or frame 0, and the
refusals that keep a run folder's records from mixing two configs or a corrupt checkpoint.

Each check raises `Refused` with the one line phbench-train prints; nothing here writes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

from phbench.rundir.manifest import config_changes, recorded_config
from phbench.rundir.records import CHECKPOINT_FILE, RecordError, loop_counters


class Refused(RuntimeError):
    """A run folder that phbench-train will not train into; the message says why and what to do."""


class Resume(NamedTuple):
    """The checkpoint a run resumes from and its loop counters (`records.loop_counters`)."""

    checkpoint: Path
    counters: dict[str, Any]


def checkpoint_to_resume(run_dir: Path, resume: bool) -> Resume | None:
    """The run's last checkpoint if it should be resumed; `Refused` naming it if it is corrupt."""
    path = run_dir / CHECKPOINT_FILE
    if not (resume and path.exists()):
        return None
    return resume_from(
        path,
        "it was left untouched - move it away, or pass resume=false to start this run over "
        "(the old records then go to discarded/)",
    )


def resume_from(path: Path, advice: str) -> Resume:
    """`path` and its loop counters; `Refused` naming the file and `advice` if it is corrupt (a
    run's own last checkpoint, or the parent's kept pair a fork starts from)."""
    try:
        return Resume(path, loop_counters(path))
    except RecordError as error:
        raise Refused(f"corrupt checkpoint {error}; {advice}") from None


def check_same_run(run_dir: Path, config: dict) -> None:
    """`Refused` for a run dir whose records came from another config (resuming it, or calling
    it complete, would mix two runs)."""
    try:
        previous = recorded_config(run_dir)
    except RecordError as error:
        raise Refused(f"{error}; move the run dir away to start it over") from None
    changes = config_changes(previous, config) if previous is not None else []
    if changes:
        shown = "; ".join(changes[:8])
        more = f"; ... ({len(changes)} keys in all)" if len(changes) > 8 else ""
        raise Refused(
            f"{run_dir} holds a run with a different config ({shown}{more}); "
            "use another experiment_name (or hydra.run.dir=) for the new config, or move "
            "the run dir away to start it over"
        )
