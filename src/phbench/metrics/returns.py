"""Evaluation returns (Table 1 upper half, docs/metrics.md §1) and learning curves.

Inputs are eval records: DataFrames with the eval.csv columns (method, task, seed, env_frames,
episode, return, ...), one row per evaluation episode, possibly of many runs.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from phbench.metrics import stats

RUN_KEYS = ["method", "task", "seed"]


def final_returns(eval_rows: pd.DataFrame) -> pd.DataFrame:
    """Return of the final evaluation of each run.

    The final evaluation of a run is its rows at the largest env_frames; its score ``G_seed`` is
    the mean return of those episodes.

    Args:
        eval_rows: eval.csv rows of one or more runs.

    Returns:
        One row per (method, task, seed) with env_frames, final_return, final_return_std
        (sample std over episodes, ddof 1; NaN for one episode) and episodes.
    """
    last = eval_rows.groupby(RUN_KEYS)["env_frames"].transform("max")
    final = eval_rows[eval_rows["env_frames"] == last]
    grouped = final.groupby(RUN_KEYS)
    out = grouped.agg(
        env_frames=("env_frames", "max"),
        final_return=("return", "mean"),
        final_return_std=("return", lambda x: float(np.std(x, ddof=1)) if len(x) > 1 else np.nan),
        episodes=("return", "size"),
    )
    return out.reset_index()


def across_seeds(final: pd.DataFrame, column: str = "final_return") -> pd.DataFrame:
    """Best, mean, std (ddof 1) and count over seeds of a per-run column.

    Args:
        final: One row per (method, task, seed), e.g. from `final_returns`.
        column: The per-run value to aggregate.

    Returns:
        One row per (method, task) with columns best, mean, std, n_seeds.
    """
    grouped = final.groupby(["method", "task"])[column]
    out = grouped.agg(best="max", mean="mean", std=lambda x: x.std(ddof=1), n_seeds="size")
    return out.reset_index()


def frame_grid(max_env_frames: int, points: int = 101) -> np.ndarray:
    """Evenly spaced env-frame grid from 0 to `max_env_frames` inclusive.

    Shapes:
        returns (points,).
    """
    return np.linspace(0, max_env_frames, points)


def learning_curves(eval_rows: pd.DataFrame, grid: np.ndarray) -> pd.DataFrame:
    """Mean evaluation return per run, linearly interpolated onto a common env-frame grid.

    Runs are not extrapolated: grid points beyond a run's first or last evaluation are dropped
    for that run, so an unfinished run shortens the curve instead of flattening it.

    Args:
        eval_rows: eval.csv rows of one or more runs.
        grid: Env frames at which to evaluate the curves, shape (G,), increasing.

    Returns:
        Long DataFrame with columns method, task, seed, env_frames, return.
    """
    per_eval = eval_rows.groupby([*RUN_KEYS, "env_frames"])["return"].mean().reset_index()
    pieces = []
    for (method, task, seed), run in per_eval.groupby(RUN_KEYS):
        frames = run["env_frames"].to_numpy(dtype=np.float64)
        inside = grid[(grid >= frames.min()) & (grid <= frames.max())]
        values = np.interp(inside, frames, run["return"].to_numpy(dtype=np.float64))
        pieces.append(
            pd.DataFrame(
                {
                    "method": method,
                    "task": task,
                    "seed": seed,
                    "env_frames": inside,
                    "return": values,
                }
            )
        )
    if not pieces:
        return pd.DataFrame(columns=[*RUN_KEYS, "env_frames", "return"])
    return pd.concat(pieces, ignore_index=True)


def curve_bands(
    curves: pd.DataFrame,
    reps: int = stats.BOOTSTRAP_REPS,
    confidence: float = stats.CONFIDENCE,
    random_state: int = 0,
) -> pd.DataFrame:
    """Mean over seeds of learning curves with a 95% band over seeds (docs/metrics.md §9-§10).

    Below `stats.MIN_BOOTSTRAP_SEEDS` seeds (in the curve's method and task) the band is the
    Student-t interval of the mean of the seeds reaching each grid point (`band` = "t"); from that
    many, a percentile bootstrap that resamples whole seeds (one draw of seed indices per
    replicate, shared by all grid points; exact where the resample space is small; `band` =
    "bootstrap"), a replicate averaging the resampled seeds that reach the point.

    Args:
        curves: Output of `learning_curves` (method, task, seed, env_frames, return).
        reps: Bootstrap replicates where they are drawn.
        confidence: Coverage of the band.
        random_state: Seed of the numpy generator.

    Returns:
        One row per (method, task, env_frames) with mean, low, high, n_seeds, band.
    """
    pieces = []
    for (method, task), part in curves.groupby(["method", "task"], sort=False):
        table = part.pivot_table(index="seed", columns="env_frames", values="return")  # (S, G)
        values = table.to_numpy(dtype=np.float64)
        if values.shape[0] < stats.MIN_BOOTSTRAP_SEEDS:
            kind = "t"
            low, high = np.array([stats.t_interval(values[:, g]) for g in range(values.shape[1])]).T
        else:
            kind = "bootstrap"
            (draws,) = stats.resample_indices([values.shape[0]], reps, random_state)
            resampled = values[draws]  # (reps, S, G)
            counts = np.isfinite(resampled).sum(axis=1)  # (reps, G)
            sums = np.nansum(resampled, axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                means = np.where(counts > 0, sums / counts, np.nan)
            alpha = (1 - confidence) / 2
            low, high = np.nanquantile(means, [alpha, 1 - alpha], axis=0, method="inverted_cdf")
        pieces.append(
            pd.DataFrame(
                {
                    "method": method,
                    "task": task,
                    "env_frames": table.columns.to_numpy(dtype=np.float64),
                    "mean": np.nanmean(values, axis=0),
                    "low": low,
                    "high": high,
                    "n_seeds": np.isfinite(values).sum(axis=0),
                    "band": kind,
                }
            )
        )
    columns = ["method", "task", "env_frames", "mean", "low", "high", "n_seeds", "band"]
    return pd.concat(pieces, ignore_index=True) if pieces else pd.DataFrame(columns=columns)
