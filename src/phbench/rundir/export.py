"""From complete run folders to compact scores: `extract` reads a run's own records, so a run
that completed before compact scores existed converts the same way.

A run writes its compact score into ``<run dir>/scores/`` when it completes (`write_in_run`),
and `export_runs` writes every complete run of a runs folder into the committed layout
(`scores.score_folder`), with the run's manifest.json, summary.json and train.csv as
train.csv.gz (`write_run_records`), and its diagnostics.json once `reproduce/diagnose.py` has
measured it (`phbench.diagnostics`). Re-exporting unchanged runs leaves the committed bytes
unchanged; `reproduce/scores.py` prints each folder's size (docs/metrics.md gives them at
budget=cpu).
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from phbench.metrics import alignment, imagination, phase_volume, returns
from phbench.rundir import manifest, reading, records
from phbench.rundir.records import EVAL_COLUMNS, RecordError
from phbench.rundir.score_stats import ENERGY_KEYS, PHASE_KEYS, factorise, lpv_entry, window_stats
from phbench.rundir.scores import (
    FORMAT,
    IN_RUN_DIR,
    RUN_RECORDS,
    TRAIN_TRACE_FILE,
    CompactScore,
    load_npz,
    score_folder,
    write,
)

DEFAULT_ACTION_REPEAT = 2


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
        "imagined": window_stats(imagination.imagined_episode_rewards(train, frames, repeat)),
        "training_returns": window_stats(imagination.training_episode_returns(train, frames)),
        "lpv": {},
        "alignment": None,
    }
    arrays: dict[str, np.ndarray] = {}
    own = load_npz(run.probes) if run.probes is not None else {}
    shared = load_npz(run.phase_probes) if run.phase_probes is not None else {}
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
                parts = factorise(states)
                score.setdefault("stored_variance", {})[key] = float(parts.pop("kept"))
                arrays |= {f"{key}_{name}": value for name, value in parts.items()}
    if all(key in own for key in ENERGY_KEYS):
        score["alignment"] = alignment.alignment_metrics(own)
        arrays |= {key: np.asarray(own[key], dtype=np.float32) for key in ENERGY_KEYS}
    return CompactScore(score=score, eval=rows.reset_index(drop=True), arrays=arrays)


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
    """Beside a committed score: the run's manifest.json and summary.json (a run stopped early,
    such as a paired parent, has none), its train.csv behaviour columns as train.csv.gz (a fresh
    clone keeps what the run was and did) and, where the run has it, its diagnostics.json. A later
    export without one keeps the one there if it measured this run (`reading.read_diagnostics`),
    and removes it if it measured another."""
    run_dir, folder = Path(run_dir), Path(folder)
    for name in RUN_RECORDS:
        if (run_dir / name).exists():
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
