"""phbench.diagnostics: episode returns of a policy acting with its mean or its samples."""

from __future__ import annotations

import numpy as np

from phbench.diagnostics import episode_returns
from phbench.probes import LoadedRun


class CountingEnv:
    """Episodes of `length` steps; the reward of a step is its action's value, the first
    observation of an episode has reward 0 and is never last."""

    act_dim = 1

    def __init__(self, length: int) -> None:
        self.length, self.t = length, 0

    def obs(self, reward: float) -> dict[str, np.ndarray]:
        return {
            "reward": np.array([reward]),
            "is_last": np.array([self.t == self.length]),
            "is_first": np.array([self.t == 0]),
            "image": np.zeros((1, 3, 2, 2), np.uint8),
            "qpos": np.zeros((1, 2)),
            "energy": np.zeros((1, 2)),
        }

    def reset(self) -> dict[str, np.ndarray]:
        self.t = 0
        return self.obs(0.0)

    def step(self, action: np.ndarray) -> dict[str, np.ndarray]:
        self.t += 1
        return self.obs(float(action[0, 0]))


class TwoWayAgent:
    """Acts 1.0 with its mean and 3.0 with samples."""

    def act(self, obs, state, explore: bool):
        return np.array([[3.0 if explore else 1.0]]), state


def test_returns_sum_an_episodes_rewards_for_each_way_of_acting() -> None:
    loaded = LoadedRun(agent=TwoWayAgent(), cfg=None, env=CountingEnv(length=4))
    np.testing.assert_array_equal(episode_returns(loaded, 3, explore=False), [4.0] * 3)
    np.testing.assert_array_equal(episode_returns(loaded, 2, explore=True), [12.0] * 2)
