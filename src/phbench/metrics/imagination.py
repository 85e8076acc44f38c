"""Imagined rewards over the final 10% of training (Table 1 lower half, docs/metrics.md §2).

Inputs are train.csv DataFrames (Lightning CSV logger): ``env_frames``,
``train/ac/imag_reward`` (mean predicted reward over all imagined states of one update, raw
per-agent-step scale) and ``train/episode_return`` (a training episode's return, on the row of
the env frame where it ended), empty where not logged on that row.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

IMAG_REWARD = "train/ac/imag_reward"
EPISODE_RETURN = "train/episode_return"
EPISODE_ENV_FRAMES = 1000  # DMC time limit; / action repeat = agent steps per episode
WINDOW_START = 0.9  # the final 10% of the budget


def _window(train: pd.DataFrame, column: str, budget_env_frames: int) -> np.ndarray:
    """Non-empty values of `column` on rows with env_frames in (0.9 S, S]."""
    if column not in train.columns:
        return np.empty(0)
    frames = train["env_frames"]
    rows = train[(frames > WINDOW_START * budget_env_frames) & (frames <= budget_env_frames)]
    values = rows[column].to_numpy(dtype=np.float64)
    return values[~np.isnan(values)]


def imagined_episode_rewards(
    train: pd.DataFrame, budget_env_frames: int, action_repeat: int
) -> np.ndarray:
    """Per-update imagined reward on the episode-return scale, over the final 10% window.

    ``rho_u = (1000 / action_repeat) * imag_reward_u`` for updates with env_frames in
    ``(0.9 S, S]``: the mean predicted reward scaled to a 500-agent-step episode.

    Args:
        train: train.csv of one run.
        budget_env_frames: The run's budget S in env frames.
        action_repeat: Env frames per agent step.

    Returns:
        rho, shape (U,) for the U updates logged in the window.
    """
    return EPISODE_ENV_FRAMES / action_repeat * _window(train, IMAG_REWARD, budget_env_frames)


def training_episode_returns(train: pd.DataFrame, budget_env_frames: int) -> np.ndarray:
    """Returns of the training episodes that ended in ``(0.9 S, S]`` (the secondary column).

    Shapes:
        returns (N,) for the N episodes ending in the window.
    """
    return _window(train, EPISODE_RETURN, budget_env_frames)


def pooled_mean_std(samples: Sequence[np.ndarray]) -> tuple[float, float, int]:
    """Mean and sample std (ddof 1) of the values of several seeds pooled together.

    Args:
        samples: One array per seed (e.g. from `imagined_episode_rewards`).

    Returns:
        (mean, std, n); NaN for a statistic that needs more values than exist.
    """
    pooled = np.concatenate([np.asarray(s, dtype=np.float64).reshape(-1) for s in samples] or [[]])
    n = int(pooled.size)
    mean = float(pooled.mean()) if n else float("nan")
    std = float(pooled.std(ddof=1)) if n > 1 else float("nan")
    return mean, std, n


def fidelity_gap(final_return: float, imagined_mean: float) -> float:
    """``G_final - mean(rho)``: how far real returns exceed what the model imagines."""
    return final_return - imagined_mean
