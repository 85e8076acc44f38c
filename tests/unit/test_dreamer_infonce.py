"""Dreamer-InfoNCE: properties of the contrastive loss and one update on a tiny agent."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from baselines.dreamer_infonce import infonce_loss
from phbench.batch import Batch
from tests.helpers import sequence_batch, standalone_agent

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
B, T, A = 4, 16, 6


def build_agent(method: str):
    return standalone_agent(method, act_dim=A)


def random_batch(agent, image: torch.Tensor | None = None) -> Batch:
    return sequence_batch(agent, B, T, A, image)


@pytest.mark.parametrize("n", [2, 7, 64])
def test_infonce_is_log_n_for_uninformative_logits(n: int) -> None:
    # Constant keys make every logit of a row equal: the positive is indistinguishable.
    query = torch.randn(n, 5, dtype=torch.float64)
    key = torch.ones(n, 5, dtype=torch.float64)
    assert infonce_loss(query, key).item() == pytest.approx(math.log(n), rel=1e-6)
    zero_query = infonce_loss(torch.zeros(n, 5), torch.randn(n, 5))
    assert zero_query.item() == pytest.approx(math.log(n), rel=1e-6)


def test_infonce_decreases_as_pairs_align() -> None:
    torch.manual_seed(0)
    key = torch.randn(32, 16)
    noise = torch.randn(32, 16)
    mixes = (0.0, 0.3, 0.6, 1.0)
    losses = [infonce_loss(a * key + (1 - a) * noise, key).item() for a in mixes]
    assert all(a > b for a, b in zip(losses, losses[1:], strict=False)), losses
    assert losses[-1] < 0.1 * math.log(32)


def test_infonce_has_no_temperature_or_normalisation() -> None:
    # Raw dot products: scaling the query sharpens the softmax, so an aligned batch gets a
    # lower loss; a normalised or temperature-fixed loss would be scale invariant.
    torch.manual_seed(0)
    key = torch.randn(16, 8)
    assert infonce_loss(3.0 * key, key) < infonce_loss(0.3 * key, key)


@pytest.mark.filterwarnings("ignore")
def test_one_update_on_a_tiny_agent() -> None:
    agent = build_agent("dreamer_infonce")
    batch = random_batch(agent)
    before = agent.projector.weight.detach().clone()
    out = agent.training_step(batch, 0)
    assert out["latent"].deter.shape == (B, T, agent.dynamics.deter_dim)
    for name, param in agent.named_parameters():
        if param.requires_grad:
            assert param.grad is not None, name
    assert torch.isfinite(agent.projector.weight.grad).all()
    assert not torch.equal(before, agent.projector.weight)  # the optimiser stepped
