"""Reading whole run folders back: `read_run` (config, eval log, train log, summary, manifest,
probe paths), `find_runs` below a root, and the diagnostics kept beside a run."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from phbench.rundir.records import (
    DIAGNOSTICS_FILE,
    DIAGNOSTICS_FORMAT,
    DISCARDED_DIR,
    EVAL_COLUMNS,
    EVAL_FILE,
    EVAL_FLOAT_COLUMNS,
    EVAL_INT_COLUMNS,
    EVAL_STR_COLUMNS,
    HYDRA_CONFIG,
    MANIFEST_FILE,
    PHASE_PROBES_FILE,
    PROBES_FILE,
    SUMMARY_FILE,
    TRAIN_FILE,
    RecordError,
    read_json_object,
)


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
        frame = frame.astype({c: "int64" for c in EVAL_INT_COLUMNS}).astype(
            {c: "float64" for c in EVAL_FLOAT_COLUMNS}
        )
    except (ValueError, TypeError) as error:
        raise RecordError(path, f"non-numeric or empty numeric cell ({error})") from None
    return frame.astype({c: str for c in EVAL_STR_COLUMNS})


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
        summary=read_json_object(summary_path) if summary_path.exists() else None,
        probes=probes_path if probes_path.exists() else None,
        manifest=read_json_object(manifest_path) if manifest_path.exists() else None,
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
    content = read_json_object(path, "diagnostics")
    if content.get("format") != DIAGNOSTICS_FORMAT:
        found = content.get("format")
        raise RecordError(path, f"diagnostics format {found}, this code reads {DIAGNOSTICS_FORMAT}")
    if content.get("summary_sha256") != summary_sha256(folder):
        return None
    return content
