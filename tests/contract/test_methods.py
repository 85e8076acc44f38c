"""Contract of every method config (configs/method/*.yaml) with model=tiny: a new method is
tested as soon as its YAML exists."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.helpers import METHODS, act_obs, make_agent, random_batch, run_updates


@pytest.mark.parametrize("method", METHODS)
def test_update_finite_losses_and_gradient_on_every_parameter(method: str, walker_info) -> None:
    agent = make_agent(method, walker_info)
    metrics = run_updates(agent, random_batch(agent, walker_info))
    losses = {k: v for k, v in metrics.items() if k.startswith("train/loss/")}
    assert {"train/loss/policy", "train/loss/value", "train/loss/repval"} <= set(losses)
    assert all(np.isfinite(v) for v in losses.values()), losses
    missing = [n for n, p in agent.named_parameters() if p.requires_grad and p.grad is None]
    assert not missing, f"{method}: parameters without gradient: {missing}"


@pytest.mark.parametrize("method", METHODS)
def test_act_in_bounds(method: str, walker_info) -> None:
    agent = make_agent(method, walker_info)
    obs = act_obs(walker_info)
    action, state = agent.act(obs, None, explore=False)
    assert action.shape == (3, walker_info.act_dim) and np.all(np.abs(action) <= 1.0)
    sampled, _ = agent.act({**obs, "is_first": np.zeros(3, bool)}, state, explore=True)
    assert sampled.shape == action.shape and np.isfinite(sampled).all()


@pytest.mark.parametrize("method", METHODS)
def test_state_dict_round_trip_reproduces_outputs(method: str, walker_info) -> None:
    source = make_agent(method, walker_info, seed=0)
    target = make_agent(method, walker_info, seed=1)
    target.load_state_dict(source.state_dict())
    obs = act_obs(walker_info)
    outputs = []
    for agent in (source, target):
        torch.manual_seed(5)  # the posterior sample is stochastic even when acting greedily
        outputs.append(agent.act(obs, None, explore=False)[0])
    np.testing.assert_array_equal(*outputs)


@pytest.mark.parametrize("method", METHODS)
def test_same_seed_same_first_losses(method: str, walker_info) -> None:
    def first_losses() -> dict[str, float]:
        torch.manual_seed(123)
        agent = make_agent(method, walker_info, seed=0)
        torch.manual_seed(7)
        return run_updates(agent, random_batch(agent, walker_info))

    first, second = first_losses(), first_losses()
    assert first.keys() == second.keys()
    for key in first:
        assert first[key] == pytest.approx(second[key], rel=1e-6, abs=1e-9), key


def test_non_finite_loss_stops_before_the_step(walker_info) -> None:
    from phbench.agent import NonFiniteLossError

    agent = make_agent("r2dreamer", walker_info)
    batch = random_batch(agent, walker_info)
    batch.reward[0, 3] = float("nan")
    before = {k: v.clone() for k, v in agent.state_dict().items()}
    with pytest.raises(NonFiniteLossError, match="reward"):
        run_updates(agent, batch)
    for key, value in agent.state_dict().items():  # nothing was applied: the state stays finite
        torch.testing.assert_close(value, before[key], equal_nan=True)
