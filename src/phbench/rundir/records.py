"""Run records: the files one training run leaves in its folder (docs/protocol.md §4 lists them),
their atomic writes (a crash leaves the old file or the new, never a truncated one), the eval log
and summary, and the checkpoint counters. Imports no torch at import time: records are read on
machines that never train. `manifest` writes the provenance and config, `reading` reads folders.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import uuid
import zipfile
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

EVAL_COLUMNS: tuple[str, ...] = (
    "method",
    "task",
    "seed",
    "env_frames",
    "episode",
    "return",
    "length",
    "tec_work",
    "tec_heat",
    "msj",
    "wall_s",
)
"""Column order of eval.csv (contract). `length` is in agent steps, `env_frames` in env frames."""

EVAL_STR_COLUMNS = ("method", "task")
EVAL_INT_COLUMNS = ("seed", "env_frames", "episode", "length")
EVAL_FLOAT_COLUMNS = ("return", "tec_work", "tec_heat", "msj", "wall_s")

SUMMARY_KEYS: tuple[str, ...] = (
    "method",
    "task",
    "seed",
    "budget",
    "experiment",
    "env_frames",
    "final_return",
    "final_return_std",
    "updates",
    "wall_s",
    "status",
)
"""Keys every summary.json holds (contract)."""


EVAL_FILE = "eval.csv"
TRAIN_FILE = "train.csv"
SUMMARY_FILE = "summary.json"
MANIFEST_FILE = "manifest.json"
PROBES_FILE = "probes.npz"
PHASE_PROBES_FILE = "phase_probes.npz"
DIAGNOSTICS_FILE = "diagnostics.json"  # added after training (phbench.diagnostics.diagnose)
DIAGNOSTICS_FORMAT = 1
EVAL_ANIMATION_FILE = "eval_episode.gif"  # phbench.animation
CHECKPOINT_FILE = "checkpoints/last.ckpt"  # phbench.loop: the state a rerun resumes from
LOOP_STATE_KEY = "OnlineLoop"  # a checkpoint's entry under "callbacks" holding the loop's counters
STOPPED_EXIT = 143  # exit status of a run SIGTERM stopped once checkpointed (128 + SIGTERM)
HYDRA_CONFIG = Path(".hydra") / "config.yaml"


class RecordError(RuntimeError):
    """A run record that cannot be read or does not follow the contract; the message names it."""

    def __init__(self, path: Path | str, reason: str) -> None:
        self.path = Path(path)
        super().__init__(f"{self.path}: {reason}")


# -- atomic writes ------------------------------------------------------------------------------


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Replace `path` by `data` atomically (temp file in the same folder, fsync, os.replace).

    The temp file lives in the target folder because os.replace is only atomic within one
    filesystem; it is removed if anything fails before the rename.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex}.tmp"
    # os.open with mode 0o666 lets the umask decide permissions, as for any other file the run
    # writes (tempfile.mkstemp would make records readable by their owner only).
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_text(path: Path | str, text: str) -> None:
    """Replace `path` by `text` (UTF-8) atomically; see `atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path | str, obj: Any) -> None:
    """Write `obj` as indented, key-sorted JSON atomically (non-JSON values via str())."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def _fsync_dir(folder: Path) -> None:
    # Persists the rename itself; not every platform/filesystem allows opening a directory.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# -- eval.csv -----------------------------------------------------------------------------------


def _format_cell(column: str, value: Any) -> str:
    if column in EVAL_STR_COLUMNS:
        return str(value)
    if column in EVAL_INT_COLUMNS:
        if isinstance(value, float) and not value.is_integer():
            raise ValueError(f"eval column {column!r} needs an integer, got {value!r}")
        return str(int(value))
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""  # empty cell = not measured (pandas reads NaN)
    return repr(float(value))  # shortest text that round-trips the float


def _parse_cell(column: str, text: str) -> Any:
    if column in EVAL_STR_COLUMNS:
        return text
    if column in EVAL_INT_COLUMNS:
        return int(text)
    return float(text) if text != "" else math.nan


class EvalLog:
    """eval.csv of one run: one row per evaluation episode, columns `EVAL_COLUMNS` in order.

    Every change rewrites the whole file atomically (files are a few hundred rows), so the file on
    disk is always complete. On resume, call `truncate_after` with the restored frame counter to
    drop evaluations made after the checkpoint; re-running them then adds no duplicate rows.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._rows: list[dict[str, Any]] = self._load() if self.path.exists() else []

    def _load(self) -> list[dict[str, Any]]:
        try:
            with self.path.open(newline="", encoding="utf-8") as handle:
                reader = csv.DictReader(handle)
                if tuple(reader.fieldnames or ()) != EVAL_COLUMNS:
                    raise RecordError(
                        self.path, f"header {reader.fieldnames} is not {list(EVAL_COLUMNS)}"
                    )
                return [{c: _parse_cell(c, row[c]) for c in EVAL_COLUMNS} for row in reader]
        except (OSError, ValueError, csv.Error, TypeError) as error:
            raise RecordError(self.path, f"unreadable eval log ({error})") from error

    def rows(self) -> list[dict[str, Any]]:
        """Copies of the rows in file order."""
        return [dict(row) for row in self._rows]

    def append(self, rows: list[dict[str, Any]]) -> None:
        """Add rows (each with exactly the keys of `EVAL_COLUMNS`) and rewrite the file."""
        checked = []
        for row in rows:
            keys = set(row)
            if keys != set(EVAL_COLUMNS):
                missing = sorted(set(EVAL_COLUMNS) - keys)
                extra = sorted(keys - set(EVAL_COLUMNS))
                raise ValueError(f"eval row keys differ: missing {missing}, unexpected {extra}")
            checked.append({c: _parse_cell(c, _format_cell(c, row[c])) for c in EVAL_COLUMNS})
        self._rows.extend(checked)
        self._write()

    def truncate_after(self, env_frames: int) -> int:
        """Drop rows with ``env_frames > env_frames``; returns how many were dropped."""
        kept = [row for row in self._rows if row["env_frames"] <= env_frames]
        dropped = len(self._rows) - len(kept)
        self._rows = kept
        if dropped or not self.path.exists():
            self._write()
        return dropped

    def _write(self) -> None:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(EVAL_COLUMNS)
        for row in self._rows:
            writer.writerow([_format_cell(c, row[c]) for c in EVAL_COLUMNS])
        atomic_write_text(self.path, buffer.getvalue())


# -- summary ------------------------------------------------------------------------------------


def write_summary(run_dir: Path | str, summary: Mapping[str, Any]) -> None:
    """Write summary.json atomically; call it last, its presence marks the run complete.

    Raises:
        ValueError: If a key of `SUMMARY_KEYS` is missing.
    """
    missing = [key for key in SUMMARY_KEYS if key not in summary]
    if missing:
        raise ValueError(f"summary lacks keys {missing}")
    atomic_write_json(Path(run_dir) / SUMMARY_FILE, dict(summary))


def read_json_object(path: Path, what: str = "JSON") -> dict[str, Any]:
    """A JSON file holding one object; RecordError naming the file otherwise."""
    try:
        content = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise RecordError(path, f"unreadable {what} ({error})") from error
    if not isinstance(content, dict):
        raise RecordError(path, "expected a JSON object")
    return content


def read_summary(run_dir: Path | str) -> dict[str, Any]:
    """summary.json of a run folder (or of a score folder, which holds a copy); RecordError if it
    is missing or unreadable."""
    return read_json_object(Path(run_dir) / SUMMARY_FILE)


def is_complete(run_dir: Path | str) -> bool:
    """Whether the run finished: summary.json exists, parses, and has status "complete"."""
    path = Path(run_dir) / SUMMARY_FILE
    if not path.exists():
        return False
    try:
        return read_json_object(path).get("status") == "complete"
    except RecordError:
        return False


def is_fork(run_dir: Path | str) -> bool:
    """Whether a run folder holds a fork (phbench.fork): its manifest's config has a fork node."""
    path = Path(run_dir) / MANIFEST_FILE
    try:
        return bool(path.exists() and (read_json_object(path).get("config") or {}).get("fork"))
    except RecordError:
        return False


def run_folder(root: Path | str, method: str, task: str, seed: int) -> Path:
    """``<root>/<method>/<task>/seed<k>``: a run's folder below ``<runs root>/<experiment>`` (the
    layout above), and its score folder below ``<scores root>/<experiment>/<budget>``."""
    return Path(root) / method / task / f"seed{int(seed)}"


def loop_counters(checkpoint: Path | str) -> dict[str, Any]:
    """The training loop's counters saved in a checkpoint (`phbench.loop.OnlineLoop.state_dict`:
    env_frames, updates, wall_s, ...): where a resumed run starts from and how long it has
    trained. Raises RecordError naming the file if it is unreadable or holds no loop state."""
    import torch  # here only: reading records needs no torch

    path = Path(checkpoint)
    if not zipfile.is_zipfile(path):  # torch.save's format; anything else is no checkpoint
        raise RecordError(path, "not a torch.save archive (truncated or overwritten?)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    except Exception as error:  # noqa: BLE001 - any unreadable checkpoint is reported the same way
        raise RecordError(path, f"unreadable ({type(error).__name__}: {error})") from None
    if not isinstance(state, dict) or "state_dict" not in state:
        raise RecordError(path, "no state_dict in the checkpoint")
    loop_state = state.get("callbacks", {}).get(LOOP_STATE_KEY)
    if not isinstance(loop_state, dict):
        raise RecordError(path, "no training-loop state in the checkpoint")
    return dict(loop_state)


# Records of a training attempt (not the run's identity: manifest and config stay in place).
ATTEMPT_RECORDS = (
    EVAL_FILE,
    TRAIN_FILE,
    SUMMARY_FILE,
    PROBES_FILE,
    PHASE_PROBES_FILE,
    DIAGNOSTICS_FILE,
    EVAL_ANIMATION_FILE,
    "checkpoints",
    "tensorboard",
    "wandb",
)
DISCARDED_DIR = "discarded"


def set_aside_attempt(run_dir: Path | str) -> Path | None:
    """Move an earlier attempt's records to ``discarded/<UTC time>/`` before a fresh start.

    A run that starts from frame 0 in a folder with records (killed before its first
    checkpoint, or `resume=false`) would otherwise append duplicate evaluations to them; moved
    aside, nothing is lost and the new records are those of one attempt. Returns the folder the
    records went to, or None if there were none.
    """
    run_dir = Path(run_dir)
    present = [name for name in ATTEMPT_RECORDS if (run_dir / name).exists()]
    if not present:
        return None
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    target = run_dir / DISCARDED_DIR / stamp
    target.mkdir(parents=True)
    for name in present:
        os.replace(run_dir / name, target / name)  # same file system: atomic per entry
    return target
