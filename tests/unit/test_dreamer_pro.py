"""DreamerPro: augmentation, Sinkhorn targets, EMA targets and the prototype freeze."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from baselines.dreamer_pro import random_shift, sinkhorn
from phbench.batch import Batch
from tests.helpers import sequence_batch, standalone_agent

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
B, T, A = 4, 16, 6


def build_agent(method: str):
    return standalone_agent(method, act_dim=A)


def random_batch(agent, image: torch.Tensor | None = None) -> Batch:
    return sequence_batch(agent, B, T, A, image)


@pytest.fixture(scope="module")
def agent():
    return build_agent("dreamer_pro")


# -- Sinkhorn ------------------------------------------------------------------------------------
def cosine_scores(seed: int, n: int = 96, K: int = 40) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    samples = F.normalize(torch.randn(n, 8, generator=generator), dim=-1)
    return samples @ F.normalize(torch.randn(K, 8, generator=generator), dim=-1).T  # (n, K)


@pytest.mark.parametrize("seed", range(3))
def test_sinkhorn_marginals_are_uniform(seed: int) -> None:
    scores = cosine_scores(seed)
    n, K = scores.shape
    q = sinkhorn(scores, eps=0.5, iters=3)
    assert (q >= 0).all()
    torch.testing.assert_close(q.sum(1), torch.ones(n))  # each sample is a distribution
    torch.testing.assert_close(q.sum(0), torch.full((K,), n / K), rtol=0.01, atol=0)


@pytest.mark.parametrize("seed", range(3))
def test_sinkhorn_converges_to_uniform_prototype_totals_at_small_eps(seed: int) -> None:
    # At eps 0.05 the start is far from balanced: 3 iterations (the method's setting) only
    # approach the equal partition, which more iterations reach.
    scores = cosine_scores(seed)
    n, K = scores.shape
    error = []
    for iters in (1, 3, 10, 100):
        q = sinkhorn(scores, eps=0.05, iters=iters)
        torch.testing.assert_close(q.sum(1), torch.ones(n))
        error.append(((q.sum(0) - n / K).abs().max() / (n / K)).item())
    assert error == sorted(error, reverse=True) and error[-1] < 1e-4, error


def test_sinkhorn_is_uniform_for_constant_scores() -> None:
    q = sinkhorn(torch.full((10, 4), 0.3), eps=0.05, iters=3)
    torch.testing.assert_close(q, torch.full((10, 4), 0.25))


def close(actual: torch.Tensor, expected: torch.Tensor) -> None:
    # Images are on the 0..255 scale: 0.01 is far below one grey level (fp32 grid coordinates).
    torch.testing.assert_close(actual, expected, atol=0.01, rtol=0)


# -- random shift --------------------------------------------------------------------------------
def test_random_shift_keeps_shape_and_is_identity_at_zero_shift() -> None:
    image = 255 * torch.rand(2, 5, 3, 64, 64)
    pad = 3
    shifted = random_shift(image, torch.full((2, 2), pad), pad)
    assert shifted.shape == image.shape
    close(shifted, image)


def test_random_shift_translates_by_whole_pixels_with_replicated_edges() -> None:
    image = 255 * torch.rand(1, 2, 3, 64, 64)
    pad = 3
    # The crop window sits 2 px lower and 1 px further left than the centred one.
    shifted = random_shift(image, torch.tensor([[pad + 2, pad - 1]]), pad)
    # Output (i, j) shows input (i + 2, j - 1): the content moves up by 2 and right by 1.
    close(shifted[..., :-2, 1:], image[..., 2:, :-1])
    close(shifted[..., :-2, 0], image[..., 2:, 0])
    close(shifted[..., -1, 1:], image[..., -1, :-1])


def test_augmentation_is_constant_across_time(agent) -> None:
    # A still video stays still: one offset per sequence, the same at every step.
    frame = torch.randint(0, 256, (B, 1, 3, 64, 64), dtype=torch.uint8)
    batch = random_batch(agent, image=frame.expand(B, T, 3, 64, 64).contiguous())
    torch.manual_seed(3)
    views = agent.augment(batch)  # (2B, T, C, H, W)
    assert views.shape == (2 * B, T, 3, 64, 64)
    assert torch.equal(views, views[:, :1].expand_as(views))
    # ... while different sequences (and the two views of one) get different offsets.
    moved = (views - batch.image.float().repeat(2, 1, 1, 1, 1)).abs().amax((1, 2, 3, 4)) > 0.5
    assert moved.any()


# -- EMA targets and prototypes -------------------------------------------------------------------
def test_ema_update_moves_targets_by_the_stated_fraction() -> None:
    agent = build_agent("dreamer_pro")
    assert all(not p.requires_grad for p in agent.ema_encoder.parameters())
    assert all(not p.requires_grad for p in agent.ema_obs_proj.parameters())
    # Construction is the hard copy of the first update.
    for online, target in zip(
        agent.encoder.parameters(), agent.ema_encoder.parameters(), strict=True
    ):
        assert torch.equal(online, target)
    with torch.no_grad():
        for target in [*agent.ema_encoder.parameters(), *agent.ema_obs_proj.parameters()]:
            target.zero_()
    updates = int(agent.ema_updates)
    agent.on_update_end({})
    f = agent.ema_fraction
    assert f == 0.05 and int(agent.ema_updates) == updates + 1
    pairs = [
        *zip(agent.encoder.parameters(), agent.ema_encoder.parameters(), strict=True),
        *zip(agent.obs_proj.parameters(), agent.ema_obs_proj.parameters(), strict=True),
    ]
    for online, target in pairs:
        torch.testing.assert_close(target, f * online)


def test_prototypes_stay_unit_norm(agent) -> None:
    assert agent.prototypes.shape == (2500, 32)
    torch.testing.assert_close(agent.prototypes.norm(dim=-1), torch.ones(2500))
    with torch.no_grad():
        agent.prototypes.mul_(torch.rand(2500, 1) + 0.5)
    agent.on_update_end({})
    torch.testing.assert_close(agent.prototypes.norm(dim=-1), torch.ones(2500))


@pytest.mark.filterwarnings("ignore")
def test_prototype_gradient_is_zero_while_frozen_and_nonzero_after() -> None:
    agent = build_agent("dreamer_pro")
    batch = random_batch(agent)
    assert agent.prototypes_frozen() and agent.freeze_prototypes_updates == 10_000
    before = agent.prototypes.detach().clone()
    agent.training_step(batch, 0)
    assert agent.prototypes.grad is not None and not agent.prototypes.grad.any()
    # Only the re-normalisation touched them (they were unit already).
    torch.testing.assert_close(agent.prototypes, before)
    assert agent.obs_proj.weight.grad.any() and agent.feat_proj.weight.grad.any()

    agent.set_mirrored("ema_updates", agent.freeze_prototypes_updates)  # as from a checkpoint
    assert not agent.prototypes_frozen()
    agent.training_step(batch, 1)
    assert agent.prototypes.grad.any()
    assert not torch.equal(agent.prototypes, before)


def test_ema_counter_survives_a_state_dict_round_trip() -> None:
    agent = build_agent("dreamer_pro")
    agent.set_mirrored("ema_updates", 1234)
    other = build_agent("dreamer_pro")
    other.load_state_dict(agent.state_dict())
    assert int(other.ema_updates) == 1234 and other.host("ema_updates") == 1234  # both copies


@pytest.mark.filterwarnings("ignore")
def test_one_update_on_a_tiny_agent() -> None:
    agent = build_agent("dreamer_pro")
    batch = random_batch(agent)
    out = agent.training_step(batch, 0)
    assert out["latent"].deter.shape == (B, T, agent.dynamics.deter_dim)
    for name, param in agent.named_parameters():
        if param.requires_grad:
            assert param.grad is not None, name
            assert torch.isfinite(param.grad).all(), name
        else:
            assert param.grad is None, name
    losses = agent.representation_losses(batch, agent.world_model_pass(batch))
    assert set(losses) == {"swav", "temp", "norm"}
    assert all(torch.isfinite(v) for v in losses.values())
