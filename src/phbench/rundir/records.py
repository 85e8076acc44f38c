"""Run records: the files one training run leaves in its folder, and how to read them back.

A run folder is ``results/runs/<experiment>/<method>/<task>/seed<k>/`` with::

    .hydra/config.yaml   the resolved config (`write_run_config`, once the run dir is checked)
    manifest.json        provenance, written at start (`write_manifest`)
    eval.csv             one row per evaluation episode (`EvalLog`, columns `EVAL_COLUMNS`)
    train.csv            the logger's metrics (read only)
    probes.npz           arrays of the final evaluation (path only; see the metrics modules)
    eval_episode.gif     the final evaluation's first episode as an animation (path only)
    phase_probes.npz     states along the experiment's shared probe trajectories, added after
                         training by phbench.probes (path only; Table 2 prefers it)
    action_effects.csv   counterfactual action probe, added after training (path only)
    scores/              the run's compact scores, written at completion (phbench.rundir.scores)
    summary.json         written last (`write_summary`); its presence marks the run complete
    discarded/<time>/    an earlier attempt's records, moved aside by a start from frame 0
                         (`set_aside_attempt`)

Every write goes through `atomic_write_text`: a crash or preemption leaves either the old file or
the new one, never a truncated file, so a resumed run and the aggregation can always trust what
they read. Nothing here imports torch at import time: records are read on machines that never
train (only `loop_counters`, which opens a checkpoint, needs it).
"""

from __future__ import annotations

import csv
import hashlib
import importlib.metadata
import io
import json
import math
import os
import re
import subprocess
import uuid
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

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

_STR_COLUMNS = ("method", "task")
_INT_COLUMNS = ("seed", "env_frames", "episode", "length")
_FLOAT_COLUMNS = ("return", "tec_work", "tec_heat", "msj", "wall_s")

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

VERSIONED_PACKAGES: tuple[str, ...] = ("torch", "lightning", "mujoco", "dm-control", "hydra-core")

EVAL_FILE = "eval.csv"
TRAIN_FILE = "train.csv"
SUMMARY_FILE = "summary.json"
MANIFEST_FILE = "manifest.json"
PROBES_FILE = "probes.npz"
PHASE_PROBES_FILE = "phase_probes.npz"
ACTION_EFFECTS_FILE = "action_effects.csv"  # added after training (phbench.diagnostics)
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


# -- manifest -----------------------------------------------------------------------------------


def config_hash(config: Mapping[str, Any]) -> str:
    """sha256 of the config as canonical JSON (sorted keys, no whitespace)."""
    canonical = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def git_state(cwd: Path | str | None = None) -> dict[str, Any]:
    """Commit and dirty flag of the git checkout holding `cwd` (default: this package).

    Returns ``{"commit": "unknown", "dirty": "unknown"}`` when git or the checkout is absent
    (e.g. an installed wheel). Untracked files do not count as dirty: run folders and caches live
    in the work tree.
    """
    cwd = Path(cwd) if cwd is not None else Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10
        )
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return {"commit": "unknown", "dirty": "unknown"}
    if commit.returncode != 0 or status.returncode != 0:
        return {"commit": "unknown", "dirty": "unknown"}
    return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip())}


def package_versions(names: Iterable[str] = VERSIONED_PACKAGES) -> dict[str, str]:
    """Installed distribution versions; "not installed" for an absent one."""
    versions = {}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


# Keys that only say how a run executes or where it is filed, not what it computes; they may
# change on resume (a run folder moved to another experiment is still the same run).
RUNTIME_KEYS = (
    "torch_threads",
    "compile_norms",
    "compile",
    "cpu_bf16",
    "resume",
    "deterministic",
    "device",
    "logger",
    "experiment_name",
    "keep_checkpoints",
    "stop_after_frames",
    "paired",  # the paired experiment's plan (configs/experiment/stage2_paired.yaml)
)


def _flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat |= _flatten(value, f"{name}.")
        else:
            flat[name] = value
    return flat


# Keys added to the configs after runs were recorded, each with the value that reproduces what
# a run did before the key existed. A recorded config without such a key is read as holding
# this value, so a run started before the key was added still resumes (and still counts as the
# same cell) when the new default keeps the old behaviour; an override to another value is a
# change like any other. A new key whose default changes what is computed does not belong here.
ADDED_KEY_DEFAULTS: dict[str, Any] = {"method.constraints.kind": "energy"}


def config_changes(previous: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """Dotted keys whose values differ between two resolved configs, as "key: old -> new"
    (a missing key shows as <unset>), ignoring `RUNTIME_KEYS`. A key the recorded config lacks
    is read from `ADDED_KEY_DEFAULTS` when it is listed there."""
    old, new = _flatten(previous), _flatten(current)
    old = {key: ADDED_KEY_DEFAULTS[key] for key in new if key in ADDED_KEY_DEFAULTS} | old
    return [
        f"{key}: {old.get(key, '<unset>')} -> {new.get(key, '<unset>')}"
        for key in sorted(set(old) | set(new))
        if key.split(".")[0] not in RUNTIME_KEYS
        and (key in old, old.get(key)) != (key in new, new.get(key))
    ]


def write_run_config(run_dir: Path | str, config: Mapping[str, Any]) -> None:
    """.hydra/config.yaml: the resolved config, atomically. Written by phbench-train rather
    than Hydra (`hydra.output_subdir: null`) so that a refused command cannot overwrite the
    config of the run it was refused for."""
    from omegaconf import OmegaConf

    path = Path(run_dir) / HYDRA_CONFIG
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, OmegaConf.to_yaml(OmegaConf.create(dict(config))))


def recorded_config(run_dir: Path | str) -> dict[str, Any] | None:
    """The resolved config in the run's manifest.json; None if there is none (a new run, or a
    manifest written before configs were recorded)."""
    path = Path(run_dir) / MANIFEST_FILE
    if not path.exists():
        return None
    return _read_json(path).get("config")


def write_manifest(
    run_dir: Path | str,
    config_dict: Mapping[str, Any],
    budget_name: str,
    device: str,
    deviations: Iterable[str] = (),
) -> dict[str, Any]:
    """Write manifest.json (provenance of the run) and return its content.

    Args:
        run_dir: The run folder.
        config_dict: The resolved config as plain containers (e.g. OmegaConf.to_container).
        budget_name: Name of the budget preset (smoke, cpu, paper).
        device: Human-readable device, e.g. "cpu" or "NVIDIA H100 80GB HBM3".
        deviations: What this run does differently from the papers and reference code, one
            line each, pointing at the document that explains it (`phbench.train`
            `run_deviations`): a run says what it was.

    The top-level `git`, `device` and `start_time_utc` are those of this start; `segments` lists
    every start of the run's training in order (the first, then each resume, each with its time,
    device and git state), so a run resumed on another machine or commit says so.
    """
    path = Path(run_dir) / MANIFEST_FILE
    segment = {
        "start_time_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "device": device,
        "git": git_state(),
    }
    manifest = {
        "git": segment["git"],
        "versions": package_versions(),
        "device": device,
        "config_sha256": config_hash(config_dict),
        "config": dict(config_dict),  # what a resumed or rerun command is checked against
        "budget": budget_name,
        "deviations": list(deviations),
        "start_time_utc": segment["start_time_utc"],
        "segments": [*_earlier_segments(path), segment],
    }
    atomic_write_json(path, manifest)
    return manifest


def _earlier_segments(path: Path) -> list[dict[str, Any]]:
    """The starts recorded in an existing manifest (`starts`)."""
    if not path.exists():
        return []
    try:
        earlier = _read_json(path)
    except RecordError:
        return []  # unreadable: its history is lost, the new start is still recorded
    return starts(earlier)


def starts(manifest: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Every start of a run's training a manifest records: its ``segments``; for a manifest older
    than them, one start from its top-level keys (which are its last start's)."""
    if "segments" in manifest:
        return list(manifest["segments"])
    keys = ("start_time_utc", "device", "git")
    return [{k: manifest[k] for k in keys if k in manifest}]


# -- eval.csv -----------------------------------------------------------------------------------


def _format_cell(column: str, value: Any) -> str:
    if column in _STR_COLUMNS:
        return str(value)
    if column in _INT_COLUMNS:
        if isinstance(value, float) and not value.is_integer():
            raise ValueError(f"eval column {column!r} needs an integer, got {value!r}")
        return str(int(value))
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""  # empty cell = not measured (pandas reads NaN)
    return repr(float(value))  # shortest text that round-trips the float


def _parse_cell(column: str, text: str) -> Any:
    if column in _STR_COLUMNS:
        return text
    if column in _INT_COLUMNS:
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


def _read_json(path: Path, what: str = "JSON") -> dict[str, Any]:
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
    return _read_json(Path(run_dir) / SUMMARY_FILE)


_BF16_KERNELS_NOTE = re.compile(r", (native|emulated) bf16 kernels$")


def machine_of(device: str) -> str | None:
    """The machine a manifest's device line names (`phbench.build.describe_device`), without its
    bf16-kernel note: "cpu (AMD EPYC)" of "cpu (AMD EPYC), emulated bf16 kernels", a GPU's name
    as it is; None for the bare "cpu" of manifests written before the processor was named."""
    name = _BF16_KERNELS_NOTE.sub("", device)
    return None if name == "cpu" else name


def trained_on(folder: Path | str) -> str | None:
    """The machine (`machine_of`) that every start of a run (`starts`) trained on. None when the
    manifest is missing or unreadable, a start does not name its machine, or the starts ran on
    different ones. `folder`: a run folder or a score folder (which holds a copy)."""
    try:
        manifest = _read_json(Path(folder) / MANIFEST_FILE)
    except RecordError:
        return None
    machines = {machine_of(str(start.get("device", "cpu"))) for start in starts(manifest)}
    return machines.pop() if len(machines) == 1 else None


def is_complete(run_dir: Path | str) -> bool:
    """Whether the run finished: summary.json exists, parses, and has status "complete"."""
    path = Path(run_dir) / SUMMARY_FILE
    if not path.exists():
        return False
    try:
        return _read_json(path).get("status") == "complete"
    except RecordError:
        return False


def is_fork(run_dir: Path | str) -> bool:
    """Whether a run folder holds a fork (phbench.fork): its manifest's config has a fork node."""
    path = Path(run_dir) / MANIFEST_FILE
    try:
        return bool(path.exists() and (_read_json(path).get("config") or {}).get("fork"))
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
    ACTION_EFFECTS_FILE,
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


# -- reading whole runs -------------------------------------------------------------------------


@dataclass(frozen=True)
class RunRecord:
    """Everything the aggregation needs from one run folder.

    Attributes:
        path: The run folder.
        config: The Hydra config as nested dicts ({} if .hydra/config.yaml is absent).
        eval: eval.csv with columns `EVAL_COLUMNS` (one row per evaluation episode).
        train: train.csv, or None if absent.
        summary: summary.json, or None while the run is incomplete.
        probes: Path of probes.npz, or None if absent.
        manifest: manifest.json, or None if absent.
        phase_probes: Path of phase_probes.npz (shared probe trajectories), or None if absent.
    """

    path: Path
    config: dict[str, Any]
    eval: pd.DataFrame
    train: pd.DataFrame | None
    summary: dict[str, Any] | None
    probes: Path | None
    manifest: dict[str, Any] | None = None
    phase_probes: Path | None = None

    @property
    def complete(self) -> bool:
        """Whether summary.json marks the run complete."""
        return self.summary is not None and self.summary.get("status") == "complete"


def _read_config(path: Path) -> dict[str, Any]:
    from omegaconf import OmegaConf  # hydra-core's dependency; only needed when reading runs

    try:
        loaded = OmegaConf.load(path)
    except Exception as error:  # omegaconf/yaml raise many types for bad files
        raise RecordError(path, f"unreadable config ({error})") from error
    try:
        return OmegaConf.to_container(loaded, resolve=True)
    except Exception:
        # Hydra-only resolvers (${hydra:...}) cannot be resolved outside a Hydra app.
        return OmegaConf.to_container(loaded, resolve=False)


def _read_csv(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as error:
        raise RecordError(path, f"unreadable CSV ({error})") from error


def read_eval(path: Path | str) -> pd.DataFrame:
    """Read an eval.csv and check its columns.

    Raises:
        RecordError: Naming `path`, if it is unreadable or lacks a contract column.
    """
    path = Path(path)
    frame = _read_csv(path)
    missing = [c for c in EVAL_COLUMNS if c not in frame.columns]
    if missing:
        raise RecordError(path, f"eval log lacks columns {missing}")
    try:
        frame = frame.astype({c: "int64" for c in _INT_COLUMNS}).astype(
            {c: "float64" for c in _FLOAT_COLUMNS}
        )
    except (ValueError, TypeError) as error:
        raise RecordError(path, f"non-numeric or empty numeric cell ({error})") from None
    return frame.astype({c: str for c in _STR_COLUMNS})


def read_run(run_dir: Path | str) -> RunRecord:
    """Read one run folder.

    Raises:
        RecordError: Naming the offending file, if eval.csv is absent or any file is unreadable.
    """
    run_dir = Path(run_dir)
    eval_path = run_dir / EVAL_FILE
    if not eval_path.exists():
        raise RecordError(run_dir, "no eval.csv: not a run folder")
    config_path = run_dir / HYDRA_CONFIG
    train_path = run_dir / TRAIN_FILE
    summary_path = run_dir / SUMMARY_FILE
    probes_path = run_dir / PROBES_FILE
    manifest_path = run_dir / MANIFEST_FILE
    return RunRecord(
        path=run_dir,
        config=_read_config(config_path) if config_path.exists() else {},
        eval=read_eval(eval_path),
        train=_read_csv(train_path) if train_path.exists() else None,
        summary=_read_json(summary_path) if summary_path.exists() else None,
        probes=probes_path if probes_path.exists() else None,
        manifest=_read_json(manifest_path) if manifest_path.exists() else None,
        phase_probes=phase_path if (phase_path := run_dir / PHASE_PROBES_FILE).exists() else None,
    )


def find_runs(root: Path | str) -> list[Path]:
    """Every folder below `root` (inclusive) that holds an eval.csv, sorted; attempts set aside
    in a run's `discarded/` are not runs."""
    root = Path(root)
    if not root.exists():
        return []
    return sorted(
        path.parent
        for path in root.rglob(EVAL_FILE)
        if path.is_file() and DISCARDED_DIR not in path.relative_to(root).parts
    )


def summary_sha256(folder: Path | str) -> str | None:
    """sha256 of a run or score folder's summary.json (a score folder holds the run's bytes), None
    where it has none: what diagnostics.json names as the run it measured."""
    path = Path(folder) / SUMMARY_FILE
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else None


def read_diagnostics(folder: Path | str) -> dict[str, Any] | None:
    """A run or score folder's diagnostics.json (`phbench.diagnostics`), None where it has none
    or where it measured another run than the folder's summary.json (trained again since).

    Raises:
        RecordError: If the file is unreadable or of another format.
    """
    path = Path(folder) / DIAGNOSTICS_FILE
    if not path.exists():
        return None
    content = _read_json(path, "diagnostics")
    if content.get("format") != DIAGNOSTICS_FORMAT:
        found = content.get("format")
        raise RecordError(path, f"diagnostics format {found}, this code reads {DIAGNOSTICS_FORMAT}")
    if content.get("summary_sha256") != summary_sha256(folder):
        return None
    return content
