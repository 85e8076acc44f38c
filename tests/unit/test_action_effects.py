"""Counterfactual action effects: env snapshots, real vs model rollouts, the summary."""

import numpy as np
import pandas as pd
import pytest

from phbench.envs.dmc import DMCEnv
from phbench.metrics.action_effects import (
    ACTION_GRID,
    action_effects,
    rank_correlation,
    real_return,
    summarize,
)
from tests.helpers import standalone_agent


@pytest.fixture(scope="module")
def cartpole():
    env = DMCEnv("cartpole_balance", seed=3)
    yield env
    env.close()


def test_restore_replays_the_same_physics_and_leaves_the_env_where_it_was(cartpole) -> None:
    cartpole.reset()
    for _ in range(5):
        cartpole.step(np.array([0.3], dtype=np.float32))
    snapshot = cartpole.snapshot()
    qpos = cartpole.physics.data.qpos.copy()
    push = np.array([1.0], dtype=np.float32)
    first = real_return(cartpole, snapshot, push, horizon=6)
    again = real_return(cartpole, snapshot, push, horizon=6)
    assert first == again  # MuJoCo is deterministic from a restored state
    np.testing.assert_array_equal(cartpole.physics.data.qpos, qpos)
    # The actions really act: pushing hard left or right changes the 6-step reward.
    left = real_return(cartpole, snapshot, -push, horizon=6)
    still = real_return(cartpole, snapshot, 0 * push, horizon=6)
    assert len({round(first, 6), round(left, 6), round(still, 6)}) == 3


def test_rank_correlation_hand_cases() -> None:
    x = np.array([1.0, 2.0, 3.0, 4.0])
    assert rank_correlation(x, 10 * x + 1) == pytest.approx(1.0)
    assert rank_correlation(x, -x) == pytest.approx(-1.0)
    assert rank_correlation(x, np.array([1.0, 3.0, 2.0, 4.0])) == pytest.approx(0.8)
    assert np.isnan(rank_correlation(x, np.zeros(4)))


def test_summarize_means_over_start_states() -> None:
    rows = pd.DataFrame(
        {
            "start": [0, 0, 0, 5, 5, 5],
            "action": [-1.0, 0.0, 1.0] * 2,
            "real_return": [1.0, 2.0, 5.0, 0.0, 1.0, 3.0],  # spreads 4 and 3
            "model_return": [2.0, 2.5, 3.0, 1.0, 0.5, 0.0],  # spreads 1 and 1; rho 1 and -1
        }
    )
    assert summarize(rows) == pytest.approx(
        {"real_spread": 3.5, "model_spread": 1.0, "spread_ratio": 1.0 / 3.5, "rank_rho": 0.0}
    )


def test_untrained_model_predicts_no_action_effect(cartpole) -> None:
    """The reward head starts at zero output (outscale 0): every action's sum is 0."""
    agent = standalone_agent("r2dreamer", act_dim=cartpole.act_dim).eval()
    rows = action_effects(agent, cartpole, starts=(2, 4), horizon=3)
    assert len(rows) == 2 * len(ACTION_GRID)
    assert sorted(rows.action.unique()) == sorted(ACTION_GRID)
    assert (rows.model_return == 0.0).all() and (rows.real_return > 0).all()
    summary = summarize(rows)
    assert summary["model_spread"] == 0.0 and summary["real_spread"] > 0
    assert np.isnan(summary["rank_rho"])
