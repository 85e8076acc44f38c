"""LaProp with linear warm-up and adaptive gradient clipping (docs/backbone.md §9)."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor


@torch.no_grad()
def adaptive_clip_(params: Iterable[Tensor], ratio: float = 0.3, pmin: float = 1e-3) -> Tensor:
    """Scale each tensor's gradient so ||g|| <= ratio * max(||theta||, pmin), in place.

    Norms are Frobenius norms of whole tensors (per tensor, not per unit). Returns the global
    gradient norm before clipping (for logging).
    """
    params = [p for p in params if p.grad is not None]
    if not params:
        return torch.zeros(())
    grads = [p.grad for p in params]
    grad_norms = torch.stack(torch._foreach_norm(grads))
    param_norms = torch.stack(torch._foreach_norm(params)).clamp(min=pmin)
    factor = (grad_norms / (ratio * param_norms)).clamp(min=1.0).reciprocal()
    torch._foreach_mul_(grads, list(factor.unbind()))
    return grad_norms.norm()


class LaProp(torch.optim.Optimizer):
    """LaProp: RMS-normalise the gradient first, then apply momentum to the normalised step.

    v <- b2 v + (1-b2) g^2;  ghat = g / (sqrt(v / (1 - b2^n)) + eps);  m <- b1 m + (1-b1) lr_n ghat;
    theta <- theta - m * lr_n / EMA_n(lr), with lr_n = lr * min(1, (n + 1) / warmup) and EMA_n the
    running average (rate b1, from 0) of the learning rates used, so constant lr gives the usual
    1 - b1^n bias correction.
    """

    def __init__(
        self,
        params: Iterable[Tensor],
        lr: float = 4e-5,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-20,
        warmup: int = 1000,
    ) -> None:
        # step count and the running average of learning rates live in the param group, so
        # they are saved and restored with the optimizer's state_dict.
        super().__init__(
            params, dict(lr=lr, betas=betas, eps=eps, warmup=warmup, step=0, lr_ema=0.0)
        )

    @staticmethod
    def scheduled_lr(group: dict) -> float:
        """lr_n = lr * min(1, (n + 1) / warmup) for the group's next update n: the steps taken
        plus those the fp16 loss scaler skipped (`count_skipped_step`), as a scheduler stepped
        every update counts them."""
        n = group["step"] + group.get("skipped", 0)
        return group["lr"] * min(1.0, (n + 1) / group["warmup"])

    def count_skipped_step(self) -> None:
        """An update whose step the fp16 loss scaler skipped (non-finite gradients): the warm-up
        advances; the moments, the step count n of the bias correction and lr_ema do not."""
        for group in self.param_groups:
            group["skipped"] = group.get("skipped", 0) + 1

    @torch.no_grad()
    def step(self, closure=None):  # noqa: D102
        if closure is not None:  # Lightning passes a (no-op in manual optimisation) closure
            with torch.enable_grad():
                closure()
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            lr = self.scheduled_lr(group)
            group["step"] += 1
            group["lr_ema"] = beta1 * group["lr_ema"] + (1 - beta1) * lr
            n = group["step"]
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            grads = [p.grad for p in params]
            for p in params:
                if "exp_avg" not in self.state[p]:
                    self.state[p]["exp_avg"] = torch.zeros_like(p)
                    self.state[p]["exp_avg_sq"] = torch.zeros_like(p)
            exp_avg = [self.state[p]["exp_avg"] for p in params]
            exp_avg_sq = [self.state[p]["exp_avg_sq"] for p in params]
            torch._foreach_mul_(exp_avg_sq, beta2)
            torch._foreach_addcmul_(exp_avg_sq, grads, grads, 1 - beta2)
            denom = torch._foreach_div(exp_avg_sq, 1 - beta2**n)
            torch._foreach_sqrt_(denom)
            torch._foreach_add_(denom, group["eps"])
            normalised = torch._foreach_div(grads, denom)
            torch._foreach_mul_(exp_avg, beta1)
            torch._foreach_add_(exp_avg, normalised, alpha=(1 - beta1) * lr)
            torch._foreach_add_(params, exp_avg, alpha=-lr / group["lr_ema"])
        return None
