"""Representation objectives shared by several methods (R2-Dreamer and PH-Dreamer)."""

from __future__ import annotations

import torch
from torch import Tensor


def barlow_twins_loss(x1: Tensor, x2: Tensor, off_diagonal_weight: float) -> Tensor:
    """Barlow-Twins redundancy reduction between two views (docs/methods/r2dreamer.md).

    Columns are standardised over the N rows (unbiased std), C = xhat1^T xhat2 / N, and the
    loss is sum_i (C_ii - 1)^2 + w sum_{i != j} C_ij^2. Computed in fp32.
    Shapes: x1, x2 (N, E) -> scalar.
    """
    x1, x2 = x1.float(), x2.float()
    n = x1.shape[0]
    x1 = (x1 - x1.mean(0)) / (x1.std(0) + 1e-8)
    x2 = (x2 - x2.mean(0)) / (x2.std(0) + 1e-8)
    corr = x1.T @ x2 / n  # (E, E)
    diagonal = torch.diagonal(corr)
    on_diag = (diagonal - 1).square().sum()
    off_diag = corr.square().sum() - diagonal.square().sum()
    return on_diag + off_diagonal_weight * off_diag
