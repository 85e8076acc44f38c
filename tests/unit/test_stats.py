"""IQM, mean, std and the stratified bootstrap, on matrices small enough to check by hand."""

import numpy as np
import pytest

from phbench.metrics import stats


def test_iqm_drops_the_outer_quartiles() -> None:
    assert stats.iqm(np.array([[1.0, 2.0, 3.0, 4.0]])) == pytest.approx(2.5)
    # Runs x tasks are pooled: 8 scores, 2 cut from each end -> mean(3, 4, 5, 6).
    scores = np.array([[1.0, 8.0], [7.0, 2.0], [3.0, 6.0], [100.0, -50.0]])
    assert stats.iqm(scores) == pytest.approx((2 + 3 + 6 + 7) / 4)
    # n = 10: floor(2.5) = 2 cut from each end, the middle 6 averaged.
    assert stats.iqm(np.arange(10.0).reshape(5, 2)) == pytest.approx(np.mean(np.arange(2, 8)))


def test_mean_is_mean_of_task_means_and_std_is_pooled() -> None:
    ragged = [[0.0, 2.0], [10.0]]  # task 0 has two runs, task 1 one
    assert stats.mean(ragged) == pytest.approx((1.0 + 10.0) / 2)
    assert stats.std(np.array([[1.0], [3.0]])) == pytest.approx(np.sqrt(2.0))
    assert np.isnan(stats.std(np.array([[1.0]])))


def test_missing_scores_are_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        stats.iqm(np.array([[1.0, np.nan]]))
    with pytest.raises(ValueError, match="at least one run"):
        stats.mean([[1.0], []])


def test_bootstrap_two_runs_covers_both_extremes() -> None:
    # Resampled means of [0, 1] are 0, 0.5, 1 with probability 1/4, 1/2, 1/4, so the
    # 2.5% and 97.5% percentiles are 0 and 1.
    low, high = stats.stratified_bootstrap_ci(np.array([[0.0], [1.0]]), stats.mean, reps=2000)
    assert (low, high) == (0.0, 1.0)


def test_bootstrap_is_stratified_by_task() -> None:
    # Runs vary only across tasks: a stratified resample always has 2 runs of each task, so the
    # mean never moves; pooled resampling would.
    scores = np.array([[0.0, 10.0], [0.0, 10.0]])
    assert stats.stratified_bootstrap_ci(scores, stats.mean) == (5.0, 5.0)
    assert stats.stratified_bootstrap_ci(scores, stats.iqm) == (5.0, 5.0)


def test_bootstrap_is_seeded_and_brackets_the_estimate() -> None:
    scores = np.random.default_rng(3).normal(size=(5, 6))
    first = stats.stratified_bootstrap_ci(scores, random_state=7)
    assert first == stats.stratified_bootstrap_ci(scores, random_state=7)
    assert first != stats.stratified_bootstrap_ci(scores, random_state=8)
    assert first[0] < stats.iqm(scores) < first[1]
    summary = stats.summarize(scores, random_state=7)
    assert (summary["iqm_low"], summary["iqm_high"]) == first and summary["n"] == 30


@pytest.mark.parametrize("statistic", [stats.iqm, stats.mean])
def test_batched_bootstrap_equals_per_replicate(statistic) -> None:
    scores = [np.random.default_rng(5).normal(size=n) for n in (3, 5, 4)]
    batched = stats.stratified_bootstrap_ci(scores, statistic, reps=300, random_state=2)
    looped = stats.stratified_bootstrap_ci(
        scores, lambda tasks: statistic(tasks), reps=300, random_state=2
    )
    assert batched == pytest.approx(looped, rel=1e-12)


def test_welch_interval_by_hand_and_as_scipy_computes_it() -> None:
    from scipy import stats as scipy_stats

    ours, base = np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 3.0])
    # Means 2 and 1, sample variances 1 and 3: Var(D) = 1/3 + 3/3 = 4/3;
    # dof = (4/3)^2 / ((1/3)^2 / 2 + 1^2 / 2) = 3.2.
    low, high = stats.welch_difference_ci([ours], [base])
    half_one = scipy_stats.t.ppf(0.975, 3.2) * np.sqrt(4 / 3)
    assert (low, high) == pytest.approx((1 - half_one, 1 + half_one))
    expected = scipy_stats.ttest_ind(ours, base, equal_var=False).confidence_interval(0.95)
    assert (low, high) == pytest.approx((expected.low, expected.high))
    # The same task twice: D unchanged, Var(D) = 2 (4/3) / 4 = 2/3, dof = (4/9) / (5/72) = 6.4.
    low, high = stats.welch_difference_ci([ours, ours], [base, base])
    half = scipy_stats.t.ppf(0.975, 6.4) * np.sqrt(2 / 3)
    assert (low, high) == pytest.approx((1 - half, 1 + half))
    assert stats.welch_difference_ci([np.full(3, 2.0)], [np.full(4, 1.0)]) == (1.0, 1.0)
    # One constant side: the one-sample t interval of the other, shifted by the constant.
    one = scipy_stats.ttest_1samp(ours, 0.0).confidence_interval(0.95)
    assert stats.welch_difference_ci([ours], [np.full(4, 0.5)]) == pytest.approx(
        (one.low - 0.5, one.high - 0.5)
    )
    # Tiny values: the degrees of freedom do not underflow.
    tiny = stats.welch_difference_ci([ours * 1e-100], [base * 1e-100])
    assert tiny == pytest.approx((1e-100 * (1 - half_one), 1e-100 * (1 + half_one)), rel=1e-9)
    with pytest.raises(ValueError, match="at least 2 seeds"):
        stats.welch_difference_ci([ours], [np.array([1.0])])


def test_with_three_seeds_welch_covers_and_the_percentile_bootstrap_does_not() -> None:
    """Normal seeds, equal means: the Welch interval holds 0 about 95% of the time, the
    percentile bootstrap of the same difference far less (it never reaches past the seeds)."""
    rng = np.random.default_rng(1)
    trials = 300
    welch = boot = 0
    for _ in range(trials):
        a, b = rng.normal(0.0, 1.0, 3), rng.normal(0.0, 2.0, 3)
        low, high = stats.welch_difference_ci([a], [b])
        welch += low <= 0 <= high
        low, high = stats.bootstrap_difference_ci([a], [b])  # exact: 3^3 x 3^3 resamples
        boot += low <= 0 <= high
    assert welch / trials > 0.92  # binomial sd at 95%: 0.9%
    assert boot / trials < 0.88


def test_t_interval_at_three_seeds_by_hand() -> None:
    # 1, 2, 6: mean 3, s = sqrt(7), t(2 df, 97.5%) = 4.302653: 3 +/- 4.302653 sqrt(7 / 3).
    half = 4.302652729911275 * np.sqrt(7 / 3)
    assert stats.t_interval([1.0, 2.0, 6.0]) == pytest.approx((3 - half, 3 + half))
    assert stats.tasks_mean_interval([np.array([1.0, 2.0, 6.0])]) == pytest.approx(
        (3 - half, 3 + half)
    )
    assert stats.t_interval([2.0, 2.0, 2.0]) == (2.0, 2.0)
    assert all(np.isnan(stats.t_interval([1.0])))


def test_exact_bootstrap_at_three_seeds_by_hand() -> None:
    """27 equally likely resamples of (1, 2, 6); the mean's 2.5% quantile is the smallest value
    whose CDF reaches 2.5%: (1,1,1) alone has p = 1/27 = 3.7%, so 1; likewise 6 at the top."""
    assert stats.resample_space([3]) == 27
    (draws,) = stats.resample_indices([3])
    assert draws.shape == (27, 3) and len({tuple(d) for d in draws}) == 27
    column = np.array([[1.0], [2.0], [6.0]])
    assert stats.stratified_bootstrap_ci(column, stats.mean) == (1.0, 6.0)
    # 80% interval, 10% quantile: the means sort as 1 (1 resample), 4/3 (3 resamples), ...: the
    # CDF first reaches 10% at 4/3 (4/27). The 90% end is the 25th of the 27 sorted means.
    means = np.sort(np.array([1.0, 2.0, 6.0])[draws].mean(axis=1))
    low, high = stats.stratified_bootstrap_ci(column, stats.mean, confidence=0.8)
    assert low == means[int(np.ceil(0.1 * 27)) - 1] == pytest.approx(4 / 3)
    assert high == means[int(np.ceil(0.9 * 27)) - 1]


def test_large_resample_spaces_are_drawn() -> None:
    assert stats.resample_space([7]) > stats.EXACT_BOOTSTRAP_LIMIT
    (draws,) = stats.resample_indices([7], reps=500)
    assert draws.shape == (500, 7)


def test_ratio_of_means_interval_by_hand() -> None:
    ours, base = np.array([1.0, 2.0, 3.0]), np.array([2.0, 4.0, 6.0])
    # A = 100 * 2 / 4 = 50; Var(A) = 50^2 (1 / (3 * 4) + 4 / (3 * 16)) = 2500 / 6; both terms
    # equal, so dof = 1 / (2 * 0.25 / 2) = 4; half-width on log A = t(4) sqrt(Var) / 50.
    half = 2.7764451051977987 * np.sqrt(2500 / 6) / 50
    low, high = stats.ratio_of_means_ci([ours], [base])
    assert (low, high) == pytest.approx((50 * np.exp(-half), 50 * np.exp(half)))
    assert low > 0
    assert all(np.isnan(stats.ratio_of_means_ci([ours[:1]], [base])))
