"""Compact per-run scores: what every table and figure needs from one complete run, small
enough to commit.

A run folder holds megabytes (checkpoints, replay, the full probe arrays); the tables need a few
numbers per run. `extract` reads a complete run folder and returns its `CompactScore`; `write`
puts it in a folder as three files::

    score.json       identity, protocol, config (without runtime keys) and its hash, the
                     final return, the imagined-reward and training-return window statistics
                     (count, mean, sum of squared deviations: pooling seeds needs no more), LPV
                     per state space and its components, energy-alignment r and NRMSE
    evaluations.csv  the run's evaluation episodes (returns, TEC terms and MSJ per episode;
                     the learning-curve points)
    probes.npz       what Figures 2 and 3 draw: the phase-space states as a low-rank float16
                     factorisation (mean + coefficients @ basis: the top `STORED_COMPONENTS`
                     axes of the first `MAX_STATES` states after burn-in, exact for h^phys of
                     up to 64 units) and PH-Dreamer's energy traces (float32)

A run writes its compact score into ``<run dir>/scores/`` when it completes (`write_in_run`),
and `export_runs` writes every complete run of a runs folder into the committed layout
``<scores root>/<experiment>/<budget>/<method>/<task>/seed<k>/``, with the run's manifest.json,
summary.json and train.csv behaviour columns (`write_run_records`), and its diagnostics.json
once `reproduce/diagnose.py` has measured it (`phbench.diagnostics`). Both extract from the run's
own records, so a run that completed before this module existed converts the same way.

Every file is written deterministically (sorted JSON, fixed zip timestamps), so re-exporting
unchanged runs leaves the committed bytes unchanged; `reproduce/scores.py` prints each folder's
size (docs/metrics.md gives them at budget=cpu).
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from phbench.metrics import alignment, imagination, phase_volume, returns
from phbench.rundir import manifest, reading, records
from phbench.rundir.records import EVAL_COLUMNS, RecordError

FORMAT = 1
SCORE_FILE = "score.json"
EVAL_FILE = "evaluations.csv"  # not eval.csv: a scores folder is no run folder (find_runs)
PROBES_FILE = "probes.npz"
IN_RUN_DIR = "scores"  # <run dir>/scores/: the compact score a completed run writes itself
MAX_STATES = 1000  # phase-space states kept for Figure 2 (after burn-in, in trajectory order)
STORED_COMPONENTS = 64  # rank of the stored factorisation (exact for h^phys of <= 64 units)
ENERGY_KEYS = ("energy_true", "energy_pred_current", "energy_pred_next")
PHASE_KEYS = ("deter_phys", "ph_x")
MIN_LPV_COMPONENTS = 2
DEFAULT_ACTION_REPEAT = 2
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


# -- extraction ---------------------------------------------------------------------------------


def lpv_components(states: np.ndarray) -> int:
    """Components of the LPV of a state cloud (N, D): `phase_volume.COMPONENTS`, or fewer
    when the latent has fewer dims or the cloud fewer than COMPONENTS + 1 states."""
    n, d = states.shape
    return min(phase_volume.COMPONENTS, d, n - 1)


def lpv_entry(states: np.ndarray) -> dict[str, Any]:
    """LPV of one state cloud with the components used, or the reason it cannot be computed."""
    k = lpv_components(states)
    entry: dict[str, Any] = {"states": int(states.shape[0]), "dims": int(states.shape[1])}
    if k < MIN_LPV_COMPONENTS:
        return entry | {"value": None, "components": k, "error": f"{k} component(s) (< 2)"}
    try:
        value = phase_volume.log_phase_volume(states, k)
    except ValueError as error:
        return entry | {"value": None, "components": k, "error": str(error)}
    return entry | {"value": value, "components": k, "error": None}


def _window_stats(values: np.ndarray) -> dict[str, float | int]:
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.size == 0:
        return {"n": 0, "mean": None, "m2": None}
    mean = float(values.mean())
    return {"n": int(values.size), "mean": mean, "m2": float(((values - mean) ** 2).sum())}


def pooled(stats: Iterable[Mapping[str, Any]]) -> tuple[float, float, int]:
    """Mean and std (ddof 1) of the values behind several `_window_stats`, pooled: the same
    numbers as `imagination.pooled_mean_std` on the concatenated values."""
    parts = [s for s in stats if s and s["n"]]
    n = sum(int(s["n"]) for s in parts)
    if n == 0:
        return math.nan, math.nan, 0
    mean = sum(s["n"] * s["mean"] for s in parts) / n
    m2 = sum(s["m2"] + s["n"] * (s["mean"] - mean) ** 2 for s in parts)
    return float(mean), float(math.sqrt(m2 / (n - 1))) if n > 1 else math.nan, n


def _factorise(states: np.ndarray) -> dict[str, np.ndarray]:
    """Top axes of the first MAX_STATES states: mean (D,), basis (k, D), coefficients (N, k)."""
    states = np.asarray(states, dtype=np.float64)[:MAX_STATES]
    mean = states.mean(axis=0)
    _, singular, vt = np.linalg.svd(states - mean, full_matrices=False)
    k = min(STORED_COMPONENTS, vt.shape[0])
    coef = (states - mean) @ vt[:k].T
    return {
        "mean": mean.astype(np.float32),
        "basis": vt[:k].astype(np.float16),
        "coef": coef.astype(np.float16),
        "kept": np.float32((singular[:k] ** 2).sum() / max((singular**2).sum(), 1e-300)),
    }


def stored_states(arrays: Mapping[str, np.ndarray], key: str) -> np.ndarray | None:
    """The phase-space states of `key` rebuilt from a compact probes.npz (N, D), or None."""
    if f"{key}_coef" not in arrays:
        return None
    coef = np.asarray(arrays[f"{key}_coef"], dtype=np.float64)
    basis = np.asarray(arrays[f"{key}_basis"], dtype=np.float64)
    return np.asarray(arrays[f"{key}_mean"], dtype=np.float64) + coef @ basis


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise RecordError(path, f"unreadable arrays ({error})") from error


def _config_without_runtime(config: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in config.items() if k not in manifest.RUNTIME_KEYS and k != "hydra"}


def _protocol(config: Mapping[str, Any], summary: Mapping[str, Any]) -> dict[str, Any]:
    budget = config.get("budget") if isinstance(config.get("budget"), dict) else {}
    model = config.get("model") if isinstance(config.get("model"), dict) else {}
    train = config.get("train") if isinstance(config.get("train"), dict) else {}
    env = config.get("env") if isinstance(config.get("env"), dict) else {}
    return {
        "budget_env_frames": int(budget.get("env_frames", summary["env_frames"])),
        "model": model.get("name"),
        "train_ratio": train.get("train_ratio"),
        "action_repeat": int(env.get("action_repeat", DEFAULT_ACTION_REPEAT)),
    }


def extract(run_dir: Path | str) -> CompactScore:
    """The compact score of a complete run folder.

    Raises:
        RecordError: Naming the folder, if the run is not complete or a record is unreadable.
    """
    run = reading.read_run(run_dir)
    if not run.complete:
        raise RecordError(run.path, "not a complete run (no summary.json with status complete)")
    summary = run.summary
    config = _config_without_runtime(run.config)
    protocol = _protocol(run.config, summary)
    method, task, seed = str(summary["method"]), str(summary["task"]), int(summary["seed"])
    rows = run.eval[list(EVAL_COLUMNS)]
    if len(rows) and set(zip(rows["method"], rows["task"], rows["seed"], strict=True)) != {
        (method, task, seed)
    }:
        raise RecordError(run.path, f"eval.csv rows are not all of {method}/{task}/seed{seed}")
    final = returns.final_returns(rows) if len(rows) else None
    frames, repeat = protocol["budget_env_frames"], protocol["action_repeat"]
    train = run.train if run.train is not None else pd.DataFrame({"env_frames": []})
    score: dict[str, Any] = {
        "format": FORMAT,
        "method": method,
        "task": task,
        "seed": seed,
        "budget": str(summary["budget"]),
        "experiment": str(summary["experiment"]),
        "env_frames": int(summary["env_frames"]),
        "updates": summary.get("updates"),
        "wall_s": summary.get("wall_s"),
        "protocol": protocol,
        "config_sha256": manifest.config_hash(config),
        "config": config,
        "final_return": float(final["final_return"].iloc[0]) if final is not None else None,
        "final_episodes": int(final["episodes"].iloc[0]) if final is not None else 0,
        "imagined": _window_stats(imagination.imagined_episode_rewards(train, frames, repeat)),
        "training_returns": _window_stats(imagination.training_episode_returns(train, frames)),
        "lpv": {},
        "alignment": None,
    }
    arrays: dict[str, np.ndarray] = {}
    own = _load_npz(run.probes) if run.probes is not None else {}
    shared = _load_npz(run.phase_probes) if run.phase_probes is not None else {}
    for source, probes in (("own", own), ("shared", shared)):
        for key in PHASE_KEYS:
            if key in probes:
                states = phase_volume.phase_states(probes, key)
                score["lpv"].setdefault(source, {})[key] = lpv_entry(states)
    # Figure 2 draws the shared trajectories when they exist, like Table 2.
    drawn = shared if any(k in shared for k in PHASE_KEYS) else own
    score["phase_source"] = "shared" if drawn is shared and shared else "own"
    for key in PHASE_KEYS:
        if key in drawn:
            states = phase_volume.phase_states(drawn, key)
            if len(states):
                parts = _factorise(states)
                score.setdefault("stored_variance", {})[key] = float(parts.pop("kept"))
                arrays |= {f"{key}_{name}": value for name, value in parts.items()}
    if all(key in own for key in ENERGY_KEYS):
        score["alignment"] = alignment.alignment_metrics(own)
        arrays |= {key: np.asarray(own[key], dtype=np.float32) for key in ENERGY_KEYS}
    return CompactScore(score=score, eval=rows.reset_index(drop=True), arrays=arrays)


# -- files --------------------------------------------------------------------------------------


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
    return _load_npz(path) if path.exists() else {}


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


RUN_RECORDS = (records.MANIFEST_FILE, records.SUMMARY_FILE)  # copied beside the score
TRAIN_TRACE_FILE = "train.csv.gz"


def train_trace_bytes(run_dir: Path | str) -> bytes:
    """Every column of train.csv (the actor-critic's, every loss, the raw KL, the optimiser's,
    each method's own terms, episode returns), 6 significant digits, gzipped deterministically:
    what reproduce/stage2_traces.py reads and what a committed run is diagnosed from (about
    0.25 MB per 2,000 updates of a PH-Dreamer run). Score folders exported before every column
    was kept hold the behaviour columns only (no losses)."""
    import gzip

    train = pd.read_csv(Path(run_dir) / "train.csv", low_memory=False)
    text = train.to_csv(index=False, float_format="%.6g")
    buffer = io.BytesIO()
    with gzip.GzipFile(fileobj=buffer, mode="wb", mtime=0, filename="") as handle:
        handle.write(text.encode("utf-8"))
    return buffer.getvalue()


def write_run_records(run_dir: Path | str, folder: Path | str) -> None:
    """Beside a committed score: the run's manifest.json and summary.json, its train.csv
    behaviour columns as train.csv.gz (a fresh clone keeps what the run was and did) and, where
    the run has it, its diagnostics.json. A later export without one keeps the one there if it
    measured this run (`reading.read_diagnostics`), and removes it if it measured another."""
    run_dir, folder = Path(run_dir), Path(folder)
    for name in RUN_RECORDS:
        records.atomic_write_bytes(folder / name, (run_dir / name).read_bytes())
    if (run_dir / records.DIAGNOSTICS_FILE).exists():
        data = (run_dir / records.DIAGNOSTICS_FILE).read_bytes()
        records.atomic_write_bytes(folder / records.DIAGNOSTICS_FILE, data)
    elif reading.read_diagnostics(folder) is None:
        (folder / records.DIAGNOSTICS_FILE).unlink(missing_ok=True)
    if (run_dir / "train.csv").exists():
        records.atomic_write_bytes(folder / TRAIN_TRACE_FILE, train_trace_bytes(run_dir))


def write_in_run(run_dir: Path | str) -> Path:
    """Write a complete run's compact score into ``<run dir>/scores/`` (called at completion)."""
    return write(extract(run_dir), Path(run_dir) / IN_RUN_DIR)


def export_run(run_dir: Path | str, scores_root: Path | str, experiment: str | None = None) -> Path:
    """One complete run's folder in the scores layout: its compact score and, beside it, its run
    records (`write_run_records`), as a study writes it when the run completes. `experiment`:
    the folder below `scores_root`; default the run's own experiment name."""
    compact = extract(run_dir)
    return _export(compact, run_dir, scores_root, experiment or str(compact.score["experiment"]))


def _export(
    compact: CompactScore, run_dir: Path | str, scores_root: Path | str, experiment: str
) -> Path:
    folder = write(compact, score_folder(scores_root, compact.score, experiment))
    write_run_records(run_dir, folder)
    return folder


def export_runs(
    runs_dir: Path | str, scores_root: Path | str, experiment: str | None = None
) -> list[Path]:
    """Write the compact score of every complete run below `runs_dir` into the scores layout.

    Args:
        runs_dir: ``<runs root>/<experiment_name>`` (or one run folder).
        scores_root: e.g. results/scores.
        experiment: Folder name below `scores_root`; default the name of `runs_dir`.

    Raises:
        RecordError: If two complete runs are the same (method, task, seed, budget), naming both.

    Returns:
        The score folders written, sorted.
    """
    runs_dir = Path(runs_dir)
    experiment = experiment or runs_dir.name
    seen: dict[tuple, Path] = {}
    written = []
    for run_dir in reading.find_runs(runs_dir):
        if not records.is_complete(run_dir) or records.is_fork(run_dir):
            continue  # a fork shares its parent's (method, task, seed): reproduce/paired.py
        compact = extract(run_dir)
        key = (*compact.identity, compact.score["budget"])
        if key in seen:
            raise RecordError(
                run_dir,
                f"same run ({key[0]}/{key[1]}/seed{key[2]}, budget {key[3]}) as {seen[key]}: "
                "move one of them away",
            )
        seen[key] = run_dir
        written.append(_export(compact, run_dir, scores_root, experiment))
    return sorted(written)
