"""Compact per-run scores: what every table and figure needs from one complete run, small
enough to commit. This module holds the type, its files and the folder layout; `export` makes
them from run folders.

A run folder holds megabytes (checkpoints, replay, the full probe arrays); the tables need a few
numbers per run. A `CompactScore` is written by `write` into a folder as three files::

    score.json       identity, protocol, config (without runtime keys) and its hash, the
                     final return, the imagined-reward and training-return window statistics
                     (count, mean, sum of squared deviations: pooling seeds needs no more), LPV
                     per state space and its components, energy-alignment r and NRMSE
    evaluations.csv  the run's evaluation episodes (returns, TEC terms and MSJ per episode;
                     the learning-curve points)
    probes.npz       what Figures 2 and 3 draw: the phase-space states as a low-rank float16
                     factorisation (mean + coefficients @ basis: the top
                     `score_stats.STORED_COMPONENTS` axes of the first `score_stats.MAX_STATES`
                     states after burn-in, exact for h^phys of up to 64 units) and PH-Dreamer's
                     energy traces (float32)

Committed scores live in ``<scores root>/<experiment>/<budget>/<method>/<task>/seed<k>/``
(`score_folder`), beside the run's `RUN_RECORDS` and `TRAIN_TRACE_FILE`. Every file is written
deterministically (sorted JSON, fixed zip timestamps), so rewriting an unchanged score leaves
the committed bytes unchanged.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from phbench.rundir import reading, records
from phbench.rundir.records import EVAL_COLUMNS, RecordError

FORMAT = 1
SCORE_FILE = "score.json"
EVAL_FILE = "evaluations.csv"  # not eval.csv: a scores folder is no run folder (find_runs)
PROBES_FILE = "probes.npz"
IN_RUN_DIR = "scores"  # <run dir>/scores/: the compact score a completed run writes itself
RUN_RECORDS = (records.MANIFEST_FILE, records.SUMMARY_FILE)  # copied beside the score
TRAIN_TRACE_FILE = "train.csv.gz"
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


@dataclass
class CompactScore:
    """One run's compact score: `score` (score.json), `eval` rows, `arrays` (probes.npz)."""

    score: dict[str, Any]
    eval: pd.DataFrame
    arrays: dict[str, np.ndarray]

    @property
    def identity(self) -> tuple[str, str, int]:
        return str(self.score["method"]), str(self.score["task"]), int(self.score["seed"])


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an .npz file, read at once (RecordError naming the file if unreadable)."""
    try:
        with np.load(path) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise RecordError(path, f"unreadable arrays ({error})") from error


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """An .npz archive of `arrays` with fixed timestamps (same arrays, same bytes)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name in sorted(arrays):
            body = io.BytesIO()
            np.lib.format.write_array(body, np.asarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, body.getvalue())
    return buffer.getvalue()


def eval_text(rows: pd.DataFrame) -> str:
    """evaluations.csv text: eval.csv rows, in `EVAL_COLUMNS` order (floats as shortest repr)."""
    log = io.StringIO()
    log.write(",".join(EVAL_COLUMNS) + "\n")
    for row in rows[list(EVAL_COLUMNS)].itertuples(index=False):
        cells = []
        for column, value in zip(EVAL_COLUMNS, row, strict=True):
            cells.append(records._format_cell(column, value))
        log.write(",".join(cells) + "\n")
    return log.getvalue()


def write(compact: CompactScore, folder: Path | str) -> Path:
    """Write score.json, evaluations.csv and probes.npz into `folder` (each atomically)."""
    folder = Path(folder)
    text = json.dumps(_json_safe(compact.score), indent=1, sort_keys=True) + "\n"
    records.atomic_write_text(folder / SCORE_FILE, text)
    records.atomic_write_text(folder / EVAL_FILE, eval_text(compact.eval))
    if compact.arrays:
        records.atomic_write_bytes(folder / PROBES_FILE, npz_bytes(compact.arrays))
    else:
        (folder / PROBES_FILE).unlink(missing_ok=True)
    return folder


def read(folder: Path | str) -> CompactScore:
    """Read a folder written by `write` (probes.npz is read lazily by `arrays_of`).

    Raises:
        RecordError: Naming the file, if one is unreadable or of another format.
    """
    folder = Path(folder)
    path = folder / SCORE_FILE
    try:
        score = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        raise RecordError(path, f"unreadable score ({error})") from error
    if score.get("format") != FORMAT:
        raise RecordError(path, f"score format {score.get('format')}, this code reads {FORMAT}")
    rows = reading.read_eval(folder / EVAL_FILE)
    return CompactScore(score=score, eval=rows, arrays={})


def arrays_of(folder: Path | str) -> dict[str, np.ndarray]:
    """probes.npz of a compact score folder ({} if it has none)."""
    path = Path(folder) / PROBES_FILE
    return load_npz(path) if path.exists() else {}


def budget_folder(scores_root: Path | str, experiment: str, budget: str) -> Path:
    """``<scores root>/<experiment>/<budget>``: the score folders of one experiment and budget."""
    return Path(scores_root) / experiment / str(budget)


def score_folder(scores_root: Path | str, score: Mapping[str, Any], experiment: str) -> Path:
    """``<scores root>/<experiment>/<budget>/<method>/<task>/seed<k>``."""
    return records.run_folder(
        budget_folder(scores_root, experiment, str(score["budget"])),
        str(score["method"]),
        str(score["task"]),
        int(score["seed"]),
    )
