"""A non-finite loss leaves every tensor of the agent as it was before the update.

A fresh agent's reward, continue and critic heads output exactly zero (zero-initialised output
layers), so the slow critic's EMA step and the return normaliser change nothing on it. These
tests first give every parameter random weights, as in a trained agent, so that the state an
update touches before its loss exists really moves.
"""

from __future__ import annotations

import pytest
import torch

from phbench.agent import NonFiniteLossError
from tests.helpers import METHODS, make_agent, random_batch, without_trainer


def trained_looking_agent(method: str, env, stage: int = 1):
    """A tiny agent with random weights in every head, its clock inside the given stage."""
    agent = without_trainer(make_agent(method, env))
    generator = torch.Generator().manual_seed(11)
    with torch.no_grad():
        for parameter in agent.parameters():
            parameter.add_(0.05 * torch.randn(parameter.shape, generator=generator))
    agent.budget_frames = 10_000
    agent.set_env_frames(1_000 if stage == 1 else 9_000)  # PH-Dreamer: stage 1 or stage 2
    return agent


def nan_reward_batch(agent, env):
    batch = random_batch(agent, env)
    batch.reward[0, 3] = float("nan")
    return batch


def cloned_state(agent) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in agent.state_dict().items()}


def changed(agent, before: dict[str, torch.Tensor]) -> list[str]:
    return [k for k, v in agent.state_dict().items() if not torch.equal(v, before[k])]


CASES = [(m, 1) for m in METHODS] + [(m, 2) for m in METHODS if m.startswith("ph_dreamer")]


@pytest.mark.parametrize(("method", "stage"), CASES, ids=[f"{m}-stage{s}" for m, s in CASES])
def test_nan_reward_raises_and_leaves_the_state_unchanged(method, stage, walker_info) -> None:
    agent = trained_looking_agent(method, walker_info, stage)
    before = cloned_state(agent)
    # Stage 2 has no reward loss: the NaN reaches the replay value loss's targets.
    with pytest.raises(NonFiniteLossError, match="reward" if stage == 1 else "repval"):
        agent.training_step(nan_reward_batch(agent, walker_info), 0)
    assert changed(agent, before) == []


def test_the_update_body_does_change_state_before_the_check(walker_info) -> None:
    """What the restore undoes: without it, the slow critic and the return quantiles have moved
    when the NaN is found (so the test above fails if training_step stops restoring)."""
    agent = trained_looking_agent("r2dreamer", walker_info)
    before = cloned_state(agent)
    with pytest.raises(NonFiniteLossError):
        agent.update_step(nan_reward_batch(agent, walker_info))
    moved = changed(agent, before)
    assert "behavior.return_norm.quantiles" in moved
    slow = [k for k in moved if k.startswith("behavior.slow_critic.")]
    assert len(slow) == len(list(agent.behavior.slow_critic.parameters()))
    assert not [k for k in moved if not k.startswith("behavior.")]  # no trainable step


def test_a_finite_update_still_changes_the_slow_critic_and_parameters(walker_info) -> None:
    """The snapshot is only put back on error: a finite update keeps its state changes."""
    agent = trained_looking_agent("r2dreamer", walker_info)
    before = cloned_state(agent)
    agent.training_step(random_batch(agent, walker_info), 0)
    moved = changed(agent, before)
    assert "behavior.return_norm.quantiles" in moved
    assert any(k.startswith("behavior.slow_critic.") for k in moved)
    assert any(k.startswith("encoder.") for k in moved)  # the optimiser step happened
