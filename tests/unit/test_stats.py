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
