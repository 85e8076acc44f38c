"""Aggregate statistics over a (runs, tasks) score matrix, as defined by rliable.

rliable (Agarwal et al., "Deep RL at the Edge of the Statistical Precipice", NeurIPS 2021):
the interquartile mean is the 25% trimmed mean of all runs x tasks scores pooled, and
confidence intervals come from a stratified bootstrap that resamples runs with replacement
independently within each task. Implemented here without the rliable package.

A "score matrix" is ``(R, T)``: R runs (seeds) of each of T tasks. Where tasks have different
numbers of runs, pass a sequence of T one-dimensional arrays instead; every function accepts both.

Which statistic when (docs/metrics.md §9): below `MIN_BOOTSTRAP_SEEDS` seeds a cell shows the
mean, its sample std and a Student-t interval of the mean (`t_interval`, `tasks_mean_interval`),
and differences a Welch t interval (`welch_difference_ci`): with 3 seeds the IQM trims nothing and
a percentile bootstrap cannot reach past the seeds' extremes. From `MIN_BOOTSTRAP_SEEDS` seeds
the IQM with a stratified bootstrap, as rliable recommends; the bootstrap is exact (every
resample enumerated) when the resample space has at most `EXACT_BOOTSTRAP_LIMIT` members, else
`BOOTSTRAP_REPS` Monte Carlo draws.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np
from scipy import stats as scipy_stats

ScoreMatrix = np.ndarray | Sequence[Sequence[float]]

BOOTSTRAP_REPS = 20_000  # Monte Carlo draws where the resample space is too large to enumerate
EXACT_BOOTSTRAP_LIMIT = 200_000  # enumerate every resample up to this many
MIN_BOOTSTRAP_SEEDS = 5  # fewer seeds: mean, std and t intervals instead of IQM and bootstrap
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
    draws = resample_indices([column.size for column in columns], reps, random_state)
    reps = len(draws[0])
    resampled = [column[draw] for column, draw in zip(columns, draws, strict=True)]  # (reps, R_t)
    if statistic is iqm:
        replicates = scipy_stats.trim_mean(np.concatenate(resampled, axis=1), 0.25, axis=1)
    elif statistic is mean:
        replicates = np.mean([sample.mean(axis=1) for sample in resampled], axis=0)
    else:
        replicates = np.array([statistic([s[i] for s in resampled]) for i in range(reps)])
    return percentile_interval(replicates, confidence)


def resample_space(sizes: Sequence[int]) -> int:
    """Ordered stratified resamples of groups of these sizes: prod_t n_t^n_t."""
    total = 1
    for n in sizes:
        total *= int(n) ** int(n)
    return total


def resample_indices(
    sizes: Sequence[int], reps: int = BOOTSTRAP_REPS, random_state: int = 0
) -> list[np.ndarray]:
    """Per group, (M, n_t) indices of M stratified resamples: every ordered resample once (each
    equally likely: the exact bootstrap distribution) when there are at most
    `EXACT_BOOTSTRAP_LIMIT`, else `reps` independent draws."""
    if resample_space(sizes) <= EXACT_BOOTSTRAP_LIMIT:
        per_group = [
            np.array(list(itertools.product(range(n), repeat=n)), dtype=np.int64).reshape(-1, n)
            for n in sizes
        ]
        grid = np.indices([len(g) for g in per_group]).reshape(len(per_group), -1)  # (T, M)
        return [g[index] for g, index in zip(per_group, grid, strict=True)]
    rng = np.random.default_rng(random_state)
    return [rng.integers(0, n, size=(reps, n)) for n in sizes]


def percentile_interval(
    replicates: np.ndarray, confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """The (1 -/+ confidence) / 2 quantiles of equally likely replicates (inverted empirical
    CDF: for an enumerated distribution, its exact quantiles)."""
    alpha = (1 - confidence) / 2
    low, high = np.quantile(replicates, [alpha, 1 - alpha], method="inverted_cdf")
    return float(low), float(high)


def bootstrap_difference_ci(
    ours: Sequence[np.ndarray],
    base: Sequence[np.ndarray],
    reps: int = BOOTSTRAP_REPS,
    confidence: float = CONFIDENCE,
    random_state: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap interval of `mean_difference`: the seeds of each side and task
    resampled independently (exactly where the resample space is small)."""
    groups = [*_columns(ours), *_columns(base)]
    draws = resample_indices([g.size for g in groups], reps, random_state)
    tasks = len(groups) // 2
    means = [g[d].mean(axis=1) for g, d in zip(groups, draws, strict=True)]
    replicates = sum((means[t] - means[tasks + t]) / tasks for t in range(tasks))
    return percentile_interval(np.asarray(replicates), confidence)


def tasks_mean_interval(scores: ScoreMatrix, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Student-t interval of `mean` (the mean over tasks of per-task means), the tasks' seeds
    independent: Var = sum_t s_t^2 / (n_t T^2), Welch-Satterthwaite degrees of freedom. With one
    task this is `t_interval`. (nan, nan) if a task has fewer than 2 runs."""
    columns = _columns(scores)
    if any(c.size < 2 for c in columns):
        return float("nan"), float("nan")
    tasks = len(columns)
    point = mean(columns)
    terms = np.array([c.var(ddof=1) / c.size / tasks**2 for c in columns])
    half = _welch_half_width(terms, [c.size for c in columns], confidence)
    return point - half, point + half


def _welch_half_width(
    terms: np.ndarray, sizes: Sequence[int], confidence: float = CONFIDENCE
) -> float:
    """Half-width of a t interval whose variance is the sum of independent `terms` c_i, each
    from a sample of `sizes[i]` values: t at the Welch-Satterthwaite degrees of freedom
    Var^2 / sum_i c_i^2 / (n_i - 1) (the c_i taken as fractions of Var: no underflow) times
    sqrt(Var); 0 when every term is 0."""
    variance = float(np.sum(terms))
    if variance == 0.0:
        return 0.0
    weights = np.asarray(terms) / variance
    dof = 1.0 / float(np.sum(weights**2 / (np.asarray(sizes, dtype=np.float64) - 1)))
    return float(scipy_stats.t.ppf((1 + confidence) / 2, dof)) * np.sqrt(variance)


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
    half = _welch_half_width(terms, [a.size for a in samples], confidence)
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
    """Student-t interval of the mean of `values`' finite entries (n - 1 degrees of freedom,
    sample std ddof 1: `tasks_mean_interval` of one task); (mean, mean) for a constant sample,
    (nan, nan) for fewer than 2 finite values."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return float("nan"), float("nan")
    return tasks_mean_interval([x], confidence)


def ratio_of_means_ci(
    ours: Sequence[np.ndarray], base: Sequence[np.ndarray], confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """Delta-method t interval of A = mean over tasks of 100 mean(ours_t) / mean(base_t) (Table
    3's normalised TEC and MSJ), both sides' seeds independent, taken on log A so that it stays
    positive: Var(A) = sum_t (100 r_t)^2 (s_o^2 / (n_o m_o^2) + s_b^2 / (n_b m_b^2)) / T^2 with
    r_t the task's ratio, Var(log A) = Var(A) / A^2, Welch-Satterthwaite degrees of freedom over
    the 2T terms; the interval is A exp(-/+ t sqrt(Var(log A))). (nan, nan) where a side of a
    task has fewer than 2 seeds or a mean of 0."""
    ours, base = _columns(ours), _columns(base)
    groups = [*ours, *base]
    if any(g.size < 2 for g in groups) or any(g.mean() == 0 for g in groups):
        return float("nan"), float("nan")
    tasks = len(ours)
    ratios = [100 * o.mean() / b.mean() for o, b in zip(ours, base, strict=True)]
    point = float(np.mean(ratios))
    terms = np.array(
        [
            r**2 * g.var(ddof=1) / (g.size * g.mean() ** 2) / tasks**2
            for r, g in zip([*ratios, *ratios], groups, strict=True)
        ]
    )
    half = _welch_half_width(terms, [g.size for g in groups], confidence) / point  # on log A
    return point * float(np.exp(-half)), point * float(np.exp(half))
