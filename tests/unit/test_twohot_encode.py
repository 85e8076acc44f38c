"""TwoHot.encode on strided targets (the critic's `slow_value[:, :-1]`): the same weights as on
a contiguous copy, computed from one explicit copy instead of bucketize's internal one."""

from __future__ import annotations

import warnings

import torch

from phbench.nets.dists import TwoHot


def test_encode_of_a_strided_view_equals_the_old_computation_bitwise() -> None:
    twohot = TwoHot()
    values = torch.randn(8, 17, generator=torch.Generator().manual_seed(0)) * 50
    values[0, :4] = torch.tensor([0.0, 1e9, -1e9, twohot.bins[140].item()])  # edges and a bin
    view = values[:, :-1]
    assert not view.is_contiguous()
    encoded = twohot.encode(view)
    # What encode computed before the explicit copy: bucketize on the strided view itself.
    bins = twohot.bins
    with warnings.catch_warnings():  # torch warns (once per process) about the strided input
        warnings.simplefilter("ignore", UserWarning)
        above = torch.bucketize(view, bins, right=True).clamp(1, len(bins) - 1)
    lo, hi = bins[above - 1], bins[above]
    weight = ((view - lo) / (hi - lo)).clamp(0.0, 1.0)
    expected = torch.zeros(*view.shape, len(bins))
    expected.scatter_(-1, (above - 1)[..., None], (1 - weight)[..., None])
    expected.scatter_add_(-1, above[..., None], weight[..., None])
    assert torch.equal(encoded, expected)
    assert torch.equal(encoded, twohot.encode(view.contiguous()))
    # and the encoding still means the target: its expectation over the bins (inside the range)
    inside = view.abs() < 1e6
    assert torch.allclose((encoded * bins).sum(-1)[inside], view[inside], rtol=1e-4, atol=1e-4)
