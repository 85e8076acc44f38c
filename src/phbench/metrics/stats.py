"""Aggregate statistics over a (runs, tasks) score matrix, as defined by rliable.

rliable (Agarwal et al., "Deep RL at the Edge of the Statistical Precipice", NeurIPS 2021):
the interquartile mean is the 25% trimmed mean of all runs x tasks scores pooled, and
confidence intervals come from a stratified bootstrap that resamples runs with replacement
independently within each task. Implemented here without the rliable package.

A "score matrix" is ``(R, T)``: R runs (seeds) of each of T tasks. Where tasks have different
numbers of runs, pass a sequence of T one-dimensional arrays instead; every function accepts both.

`welch_difference_ci` is the parametric companion of a bootstrap over few seeds: with 3 seeds a
percentile bootstrap cannot reach past the seeds' extremes and under-states the spread, a Welch
t interval does neither.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy import stats as scipy_stats

ScoreMatrix = np.ndarray | Sequence[Sequence[float]]

BOOTSTRAP_REPS = 2000
CONFIDENCE = 0.95


def _columns(scores: ScoreMatrix) -> list[np.ndarray]:
    """Split scores into one float64 array per task, checking they are finite and non-empty."""
    if isinstance(scores, np.ndarray):
        if scores.ndim != 2:
            raise ValueError(f"score matrix must be (runs, tasks), got shape {scores.shape}")
        columns = [scores[:, t].astype(np.float64) for t in range(scores.shape[1])]
    else:
        columns = [np.asarray(column, dtype=np.float64).reshape(-1) for column in scores]
    if not columns or any(column.size == 0 for column in columns):
        raise ValueError("every task needs at least one run")
    if any(not np.isfinite(column).all() for column in columns):
        raise ValueError("scores must be finite; drop missing runs before aggregating")
    return columns


def iqm(scores: ScoreMatrix) -> float:
    """Interquartile mean: the mean of the middle 50% of all runs x tasks scores.

    ``scipy.stats.trim_mean(x, 0.25)`` on the flattened scores, which cuts
    ``floor(0.25 * n)`` values from each end.

    Shapes:
        scores: (R, T), or T arrays of runs.
    """
    return float(scipy_stats.trim_mean(np.concatenate(_columns(scores)), 0.25))


def mean(scores: ScoreMatrix) -> float:
    """Mean over tasks of the per-task mean over runs (rliable's aggregate mean).

    Shapes:
        scores: (R, T), or T arrays of runs.
    """
    return float(np.mean([column.mean() for column in _columns(scores)]))


def std(scores: ScoreMatrix, ddof: int = 1) -> float:
    """Standard deviation of all runs x tasks scores pooled (sample std by default).

    Returns NaN when fewer than ``ddof + 1`` scores exist.

    Shapes:
        scores: (R, T), or T arrays of runs.
    """
    pooled = np.concatenate(_columns(scores))
    return float(np.std(pooled, ddof=ddof)) if pooled.size > ddof else float("nan")


def stratified_bootstrap_ci(
    scores: ScoreMatrix,
    statistic: Callable[[list[np.ndarray]], float] = iqm,
    reps: int = BOOTSTRAP_REPS,
    confidence: float = CONFIDENCE,
    random_state: int = 0,
) -> tuple[float, float]:
    """Percentile confidence interval of `statistic` by stratified bootstrap.

    Each replicate draws, for every task independently, as many runs as that task has, with
    replacement, and evaluates `statistic` on the resampled tasks; the interval is the
    ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` percentiles of the replicates.

    Args:
        scores: (R, T) matrix or T arrays of runs.
        statistic: Maps a list of per-task run arrays to a number (`iqm`, `mean` do).
        reps: Bootstrap replicates.
        confidence: Coverage of the interval.
        random_state: Seed of the numpy generator, so a table is reproducible.

    Returns:
        (low, high).
    """
    columns = _columns(scores)
    rng = np.random.default_rng(random_state)
    # Indices for all replicates at once, per task: (reps, R_t). iqm and mean are evaluated on all
    # replicates in one call; any other statistic once per replicate (same draws, same result).
    draws = [rng.integers(0, column.size, size=(reps, column.size)) for column in columns]
    resampled = [column[draw] for column, draw in zip(columns, draws, strict=True)]  # (reps, R_t)
    if statistic is iqm:
        replicates = scipy_stats.trim_mean(np.concatenate(resampled, axis=1), 0.25, axis=1)
    elif statistic is mean:
        replicates = np.mean([sample.mean(axis=1) for sample in resampled], axis=0)
    else:
        replicates = np.array([statistic([s[i] for s in resampled]) for i in range(reps)])
    alpha = 100 * (1 - confidence) / 2
    low, high = np.percentile(replicates, [alpha, 100 - alpha])
    return float(low), float(high)


def mean_difference(ours: Sequence[np.ndarray], base: Sequence[np.ndarray]) -> float:
    """D = mean over tasks of (mean of `ours` - mean of `base`), one array per task of each
    (same task order)."""
    return float(np.mean([a.mean() - b.mean() for a, b in zip(ours, base, strict=True)]))


def welch_difference_ci(
    ours: Sequence[np.ndarray], base: Sequence[np.ndarray], confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """Welch t interval of D = mean over tasks of (mean of `ours` - mean of `base`).

    The groups are independent samples per task: Var(D) = sum_t (s_a^2/n_a + s_b^2/n_b) / T^2
    (sample variances, ddof 1), with Welch-Satterthwaite degrees of freedom
    Var(D)^2 / sum_i (c_i^2 / (n_i - 1)) over the 2T terms c_i = s_i^2 / (n_i T^2). With one task
    this is `scipy.stats.ttest_ind(..., equal_var=False).confidence_interval()`.

    Args:
        ours, base: (R, T) matrices or T arrays of per-seed values (same task order), each
            task with >= 2 finite values.

    Returns:
        (low, high); both equal D when every sample is constant.
    """
    ours, base = _columns(ours), _columns(base)
    if len(ours) != len(base):
        raise ValueError(f"need the same tasks on both sides, got {len(ours)} and {len(base)}")
    samples = [*ours, *base]
    if any(a.size < 2 for a in samples):
        raise ValueError("a Welch interval needs at least 2 seeds per method and task")
    tasks = len(ours)
    point = mean_difference(ours, base)
    terms = np.array([a.var(ddof=1) / a.size / tasks**2 for a in samples])  # the c_i
    variance = float(terms.sum())
    if variance == 0.0:
        return point, point
    # dof = Var^2 / sum c_i^2 / (n_i - 1), with the c_i as fractions of Var (no underflow).
    weights = terms / variance
    dof = 1.0 / float(np.sum(weights**2 / np.array([a.size - 1 for a in samples])))
    half = float(scipy_stats.t.ppf((1 + confidence) / 2, dof)) * np.sqrt(variance)
    return point - half, point + half


def summarize(
    scores: ScoreMatrix, reps: int = BOOTSTRAP_REPS, random_state: int = 0
) -> dict[str, float]:
    """Mean, std, IQM and the IQM's 95% stratified-bootstrap CI of a score matrix.

    Shapes:
        scores: (R, T), or T arrays of runs.

    Returns:
        Keys mean, std, iqm, iqm_low, iqm_high, n (number of scores).
    """
    columns = _columns(scores)
    low, high = stratified_bootstrap_ci(columns, iqm, reps=reps, random_state=random_state)
    return {
        "mean": mean(columns),
        "std": std(columns),
        "iqm": iqm(columns),
        "iqm_low": low,
        "iqm_high": high,
        "n": float(sum(column.size for column in columns)),
    }


def t_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Student-t interval of the mean of `values` (n - 1 degrees of freedom, sample std ddof 1);
    (mean, mean) for a constant sample, (nan, nan) for fewer than 2 finite values."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return float("nan"), float("nan")
    point = float(x.mean())
    half = (
        float(scipy_stats.t.ppf((1 + confidence) / 2, x.size - 1)) * x.std(ddof=1) / np.sqrt(x.size)
    )
    return point - half, point + half
