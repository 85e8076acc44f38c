"""The CPU fast paths compute what the code computed before them.

Every method config (PH-Dreamer's variants in both stages), fp32 and bf16 autocast: one update
of a tiny agent on a fixed batch gives the losses, gradient norms and written-back latents
stored in tests/fixtures/update_reference.json (made by the code before the fast paths), within
fp32 or bf16 rounding, and leaves the global generator exactly where it left it (the same
random numbers were drawn).
"""

from __future__ import annotations

import json

import pytest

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
