"""The CPU fast paths compute what the code computed before them.

Every method config (PH-Dreamer's variants in both stages), fp32 and bf16 autocast: one update
of a tiny agent on a fixed batch gives the losses, gradient norms and written-back latents
stored in tests/fixtures/update_reference.json (made by the code before the fast paths), within
fp32 or bf16 rounding, and leaves the global generator exactly where it left it (the same
random numbers were drawn). The Gumbel sample's parts are checked against PyTorch's own
`exponential_` and `gumbel_softmax` bit for bit.
"""

from __future__ import annotations

import json

import pytest
import torch
import torch.nn.functional as F

from phbench.nets.rssm import RSSM, VECTORISED_EXPONENTIAL, exponential_noise
from tests.fixtures.update_reference import PATH, cases, key, update_values

REFERENCE = json.loads(PATH.read_text())
# bf16 rounds to 8 significant bits; reordering a sum or fusing two casts moves a value by a few
# of its ulps, and 16 recurrent steps carry that forward. fp32: summation order only.
TOLERANCE = {"fp32": 1e-3, "bf16": 3e-2}


@pytest.mark.parametrize(("method", "precision", "stage"), cases(), ids=lambda v: str(v))
def test_update_matches_reference(walker_info, method, precision, stage) -> None:
    expected = REFERENCE[key(method, precision, stage)]
    got = update_values(method, precision, stage, walker_info)
    assert sorted(got) == sorted(expected)
    assert got["rng_after"] == expected["rng_after"]  # same amount of randomness drawn
    rtol = TOLERANCE[precision]
    off = {
        name: (got[name], value)
        for name, value in expected.items()
        if abs(got[name] - value) > rtol * abs(value) + 1e-6
    }
    assert not off, off


@pytest.mark.parametrize("shape", [(16, 32, 16), (256, 32, 16), (5, 3)])
def test_exponential_noise_draws_what_exponential_draws(shape) -> None:
    assert VECTORISED_EXPONENTIAL  # the vectorised path is the one under test
    like = torch.zeros(shape)
    torch.manual_seed(3)
    fast, after_fast = exponential_noise(like), torch.rand(4)
    torch.manual_seed(3)
    slow, after_slow = torch.empty_like(like).exponential_(), torch.rand(4)
    assert torch.equal(fast, slow)
    assert torch.equal(after_fast, after_slow)  # the generator is left where exponential_ leaves it


def test_sample_is_the_straight_through_gumbel_softmax() -> None:
    """RSSM.sample against `F.gumbel_softmax(log unimix(p), hard=True)` on the same seed: the
    same one-hot values and the same straight-through gradient."""
    rssm = RSSM(
        16,
        3,
        stoch=8,
        classes=8,
        deter=64,
        hidden=32,
        blocks=4,
        img_layers=2,
        obs_layers=1,
        unimix=0.01,
    )
    logits = torch.randn(64, 8, 8, generator=torch.Generator().manual_seed(0)) * 3
    weights = torch.randn(64, 8, 8, generator=torch.Generator().manual_seed(1))
    results = []
    for fast in (True, False):
        x = logits.clone().requires_grad_()
        torch.manual_seed(7)
        if fast:
            y = rssm.sample(x)
        else:
            probs = 0.99 * F.softmax(x, -1) + 0.01 / 8
            y = F.gumbel_softmax(torch.log(probs), tau=1.0, hard=True)
        (y * weights).sum().backward()
        results.append((y.detach(), x.grad))
    (y_fast, g_fast), (y_ref, g_ref) = results
    assert torch.equal(y_fast, y_ref)
    assert torch.equal(y_fast.argmax(-1), y_ref.argmax(-1)) and y_ref.sum(-1).allclose(
        torch.ones(64, 8)
    )
    torch.testing.assert_close(g_fast, g_ref, rtol=1e-6, atol=1e-7)
