"""Head distributions (docs/backbone.md §5): symexp two-hot, Bernoulli, bounded normal."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def symlog(x: Tensor) -> Tensor:
    return torch.sign(x) * torch.log1p(x.abs())


def symexp(x: Tensor) -> Tensor:
    return torch.sign(x) * torch.expm1(x.abs())


class TwoHot(nn.Module):
    """Symexp-spaced two-hot categorical over 255 bins, bin 127 exactly zero.

    Targets are split between the two neighbouring bins linearly in *raw* distance, so the
    expectation of an encoded target is the target itself (inside the support).
    Shapes: logits (..., 255), target (...) -> loss (...), mean (...).
    """

    def __init__(self, bins: int = 255, limit: float = 20.0) -> None:
        super().__init__()
        assert bins % 2 == 1, bins
        half = symexp(torch.linspace(-limit, 0.0, (bins + 1) // 2, dtype=torch.float64))
        values = torch.cat([half, -half[:-1].flip(0)])  # (bins,) negatives, 0, mirrored positives
        self.register_buffer("bins", values.float(), persistent=False)
        self.centre = (bins - 1) // 2

    def encode(self, target: Tensor) -> Tensor:
        """Two-hot weights (..., bins) of raw targets (...)."""
        bins = self.bins
        # bucketize needs contiguous values (it would copy a strided view itself, with a warning)
        target = target.float().contiguous()
        above = torch.bucketize(target, bins, right=True).clamp(1, len(bins) - 1)  # first bin > y
        below = above - 1
        lo, hi = bins[below], bins[above]
        weight_above = ((target - lo) / (hi - lo)).clamp(0.0, 1.0)  # outside the range: end bin
        encoded = torch.zeros(*target.shape, len(bins), device=target.device)
        encoded.scatter_(-1, below[..., None], (1 - weight_above)[..., None])
        encoded.scatter_add_(-1, above[..., None], weight_above[..., None])
        return encoded

    def log_prob(self, logits: Tensor, target: Tensor) -> Tensor:
        return (self.encode(target) * F.log_softmax(logits.float(), -1)).sum(-1)

    def mean(self, logits: Tensor) -> Tensor:
        weighted = F.softmax(logits.float(), -1) * self.bins
        # Sum from the centre outwards so symmetric distributions give exactly 0.
        negative = weighted[..., : self.centre].flip(-1).sum(-1)
        positive = weighted[..., self.centre + 1 :].sum(-1)
        return positive + negative


def bernoulli_log_prob(logits: Tensor, target: Tensor) -> Tensor:
    """log p(target | logits) of a Bernoulli, elementwise."""
    return -F.binary_cross_entropy_with_logits(logits.float(), target.float(), reduction="none")


class BoundedNormal(torch.distributions.Normal):
    """Normal with mean tanh(m) and std in [min_std, max_std]; samples are NOT squashed.

    Shapes: raw (..., 2A) -> batch shape (..., A); log_prob/entropy summed over A.
    """

    def __init__(self, raw: Tensor, min_std: float = 0.1, max_std: float = 1.0) -> None:
        mean, std = raw.float().chunk(2, -1)
        std = (max_std - min_std) * torch.sigmoid(std + 2.0) + min_std
        super().__init__(torch.tanh(mean), std, validate_args=False)

    def log_prob(self, value: Tensor) -> Tensor:
        return super().log_prob(value).sum(-1)

    def entropy(self) -> Tensor:
        return super().entropy().sum(-1)
