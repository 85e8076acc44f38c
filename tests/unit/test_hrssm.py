"""HRSSM: cube masks, the bisimulation target, EMA targets and the gradient-free target branch."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from baselines.hrssm import cube_mask, simsr_loss, simsr_target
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
    return build_agent("hrssm")


# -- cube masks ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("length", "ratio"), [(64, 0.5), (16, 0.5), (10, 0.25)])
def test_cube_mask_hits_the_ratio_and_is_constant_within_blocks(length: int, ratio: float) -> None:
    torch.manual_seed(length)
    grid, block = 6, 4
    mask = cube_mask(length, 64, 64, grid, block, ratio)
    assert mask.shape == (length, 64, 64)
    assert set(mask.unique().tolist()) <= {0.0, 1.0}
    # Read the cells back at their centres: exactly int(ratio * 36) cells per block.
    centres = ((torch.arange(grid) + 0.5) * 64 / grid).long()
    cells = mask[:, centres][:, :, centres]  # (length, grid, grid)
    assert (cells.sum((1, 2)) == int(ratio * grid * grid)).all()
    # Nearest upsampling makes every pixel of a cell equal to the cell.
    up = F.interpolate(cells[:, None], size=(64, 64), mode="nearest")[:, 0]
    assert torch.equal(up, mask)
    assert mask.mean().item() == pytest.approx(ratio, abs=0.06)  # cells are 10 or 11 px wide
    for start in range(0, length, block):
        chunk = mask[start : start + block]
        assert torch.equal(chunk, chunk[:1].expand_as(chunk))
    blocks = mask[::block]
    assert not all(torch.equal(blocks[0], b) for b in blocks[1:])  # blocks draw afresh


def test_masked_images_share_one_mask_across_the_batch(agent) -> None:
    # Black and white sequences: after masking, exactly the masked pixels read 127.5 (0.5 in
    # [0, 1] space) in both, at the same places for every sequence of the batch.
    image = torch.zeros(B, T, 3, 64, 64, dtype=torch.uint8)
    image[1::2] = 255
    torch.manual_seed(0)
    masked = agent.online_images(random_batch(agent, image))
    assert masked.shape == image.shape and masked.dtype == torch.float32
    is_masked = masked == 127.5
    assert torch.equal(is_masked, is_masked[:1].expand_as(is_masked))
    assert torch.equal(masked[~is_masked], image.float()[~is_masked])
    assert is_masked.float().mean().item() == pytest.approx(0.5, abs=0.06)


# -- bisimulation --------------------------------------------------------------------------------
def test_bisimulation_target_is_zero_for_identical_states() -> None:
    state = torch.randn(1, 12).expand(7, 12)
    target = simsr_target(state, state.clone(), torch.full((7,), 0.3), discount=0.99)
    torch.testing.assert_close(target, torch.zeros(7, 7), atol=1e-6, rtol=0)
    # ... and positive when rewards or successors differ.
    other = simsr_target(torch.randn(7, 12), torch.randn(7, 12), torch.randn(7), 0.99)
    assert (other.fill_diagonal_(1.0) > 0).all()


def test_simsr_loss_is_zero_when_distance_matches_target() -> None:
    torch.manual_seed(0)
    x = torch.randn(9, 12)
    # With equal rewards, gamma = 1 and successors equal to the states, D == T exactly.
    assert simsr_loss(x, x, x, x, torch.zeros(9), discount=1.0).item() == pytest.approx(
        0.0, abs=1e-7
    )
    assert simsr_loss(x, x, x, x, torch.randn(9), discount=1.0).item() > 1e-3


def test_simsr_loss_trains_only_the_online_posterior() -> None:
    torch.manual_seed(0)
    feat, target_feat, prior, target_prior = (
        torch.randn(8, 5, requires_grad=True) for _ in range(4)
    )
    simsr_loss(feat, target_feat, prior, target_prior, torch.randn(8), 0.99).backward()
    assert feat.grad is not None and feat.grad.any()
    assert target_feat.grad is None and prior.grad is None and target_prior.grad is None


# -- target branch --------------------------------------------------------------------------------
def test_ema_update_moves_targets_by_the_stated_fraction() -> None:
    agent = build_agent("hrssm")
    pairs = [
        (agent.encoder, agent.target_encoder),
        (agent.dynamics, agent.target_dynamics),
        (agent.continuous_head, agent.target_continuous_head),
    ]
    with torch.no_grad():
        for _, target in pairs:
            assert all(not p.requires_grad for p in target.parameters())
            for p in target.parameters():
                p.fill_(1.0)
    agent.on_update_end({})
    f = agent.ema_fraction
    assert f == 0.05
    for online, target in pairs:
        for p, q in zip(online.parameters(), target.parameters(), strict=True):
            torch.testing.assert_close(q, f * p + (1 - f))


@pytest.mark.filterwarnings("ignore")
def test_one_update_target_branch_gets_no_gradient_and_starts_imagination() -> None:
    agent = build_agent("hrssm")
    batch = random_batch(agent)
    target_before = [p.detach().clone() for p in agent.target_dynamics.parameters()]
    out = agent.training_step(batch, 0)
    for name, param in agent.named_parameters():
        if name.startswith("target_"):
            assert not param.requires_grad and param.grad is None, name
        elif param.requires_grad:
            assert param.grad is not None and torch.isfinite(param.grad).all(), name
    assert agent.continuous_head.weight.grad.any()
    # Targets moved only by EMA towards the stepped online weights.
    online = list(agent.dynamics.parameters())
    for q0, q, p in zip(target_before, agent.target_dynamics.parameters(), online, strict=True):
        torch.testing.assert_close(q, 0.95 * q0 + 0.05 * p)

    # Imagination and the replay write-back use the clean-input target posterior (zbar_t, h_t).
    wm = agent.world_model_pass(batch)
    losses = agent.representation_losses(batch, wm)
    assert set(losses) == {"mbr", "simsr"} and all(torch.isfinite(v) for v in losses.values())
    start = agent.imagination_start(batch, wm)
    assert start is wm.extras["target_post"] and not start.stoch.requires_grad
    assert torch.equal(start.deter, wm.post.deter.detach())
    assert out["latent"].stoch.shape == (B, T, 8, 8)
    assert torch.equal(out["latent"].stoch.sum(-1), torch.ones(B, T, 8))  # one-hot samples
