"""Imagined rewards in the final 10% window, on the episode scale."""

import numpy as np
import pandas as pd
import pytest

from phbench.metrics import imagination


def _train() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "env_frames": [800, 900, 901, 950, 1000, 1004],
            "train/ac/imag_reward": [9.0, 9.0, 1.0, np.nan, 2.0, 9.0],
            "train/episode_return": [np.nan, 5.0, np.nan, 300.0, 500.0, np.nan],
        }
    )


def test_window_is_half_open_and_scaled_by_episode_length() -> None:
    rho = imagination.imagined_episode_rewards(_train(), budget_env_frames=1000, action_repeat=2)
    # (900, 1000]: rows at 901 and 1000; 500 agent steps per episode at action repeat 2.
    np.testing.assert_array_equal(rho, [500.0, 1000.0])
    returns = imagination.training_episode_returns(_train(), budget_env_frames=1000)
    np.testing.assert_array_equal(returns, [300.0, 500.0])


def test_pooled_mean_std_over_seeds() -> None:
    mean, std, n = imagination.pooled_mean_std([np.array([1.0, 2.0]), np.array([3.0])])
    assert (mean, n) == (2.0, 3) and std == pytest.approx(1.0)
    mean, std, n = imagination.pooled_mean_std([np.array([4.0])])
    assert mean == 4.0 and np.isnan(std) and n == 1
    assert np.isnan(imagination.pooled_mean_std([np.array([])])[0])
    assert imagination.fidelity_gap(700.0, 650.0) == 50.0


def test_absent_column_gives_empty_window() -> None:
    frame = pd.DataFrame({"env_frames": [950]})
    assert imagination.imagined_episode_rewards(frame, 1000, 2).size == 0
