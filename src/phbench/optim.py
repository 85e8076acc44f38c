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

    # Under fp16 AMP, torch's GradScaler calls `step` on every update for an optimiser that
    # declares this, handing it the overflow flag as a device tensor (`self.found_inf`), instead
    # of reading the flag on the host to decide whether to call it: the step then skips itself
    # on the device (`_masked_step`), so an update never waits for the GPU.
    _step_supports_amp_scaling = True

    @staticmethod
    def scheduled_lr(group: dict) -> float | Tensor:
        """lr_n = lr * min(1, (n + 1) / warmup) for the group's next update n: the steps taken
        plus those the fp16 loss scaler skipped, as a scheduler stepped every update counts
        them. A tensor once fp16 steps have kept the counters on the device."""
        ramp = (group["step"] + group.get("skipped", 0) + 1) / group["warmup"]
        return group["lr"] * (ramp.clamp(max=1.0) if isinstance(ramp, Tensor) else min(1.0, ramp))

    @torch.no_grad()
    def step(self, closure=None):  # noqa: D102
        if closure is not None:  # Lightning passes a (no-op in manual optimisation) closure
            with torch.enable_grad():
                closure()
        found_inf = getattr(self, "found_inf", None)  # set by GradScaler.step under fp16 only
        for group in self.param_groups:
            params = [p for p in group["params"] if p.grad is not None]
            for p in params:
                if "exp_avg" not in self.state[p]:
                    self.state[p]["exp_avg"] = torch.zeros_like(p)
                    self.state[p]["exp_avg_sq"] = torch.zeros_like(p)
            if found_inf is None:
                self._step(group, params)
            else:
                self._masked_step(group, params, found_inf, getattr(self, "grad_scale", None))
        return None

    def _step(self, group: dict, params: list[Tensor]) -> None:
        """One step with the counters on the host (fp32 and bf16 training)."""
        beta1, beta2 = group["betas"]
        lr = self.scheduled_lr(group)
        group["step"] += 1
        group["lr_ema"] = beta1 * group["lr_ema"] + (1 - beta1) * lr
        n = group["step"]
        if not params:
            return
        grads = [p.grad for p in params]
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

    def _masked_step(
        self, group: dict, params: list[Tensor], found_inf: Tensor, grad_scale: Tensor | None
    ) -> None:
        """`_step`'s update computed on the device and kept only where nothing asks to skip it:
        `found_inf` (the scaler's flag: non-finite fp16 gradients) and `also_skip` (a device flag
        the caller may set, e.g. a non-finite loss whose gradients are finite) both zero.

        A skipped step leaves the parameters, moments, the step count n and lr_ema as they were
        and counts one `skipped` update, which advances the warm-up. The counters become float64
        device tensors (exact integers far past any budget), made without a host-device copy;
        the step's scalars are cast to the parameters' dtype, as `_step`'s Python scalars are,
        which keeps the foreach ops on their fused kernels. `grad_scale` is the loss scale when
        the gradients are still scaled.
        """
        beta1, beta2 = group["betas"]
        device = found_inf.device
        taken = found_inf == 0
        if (also_skip := getattr(self, "also_skip", None)) is not None:
            taken = taken & ~also_skip.to(device)
        kept = taken.to(torch.float64)
        for key in ("step", "skipped", "lr_ema"):
            group[key] = device_scalar(group.get(key, 0), device)
        lr = self.scheduled_lr(group)
        step = group["step"] + kept
        lr_ema = torch.where(taken, beta1 * group["lr_ema"] + (1 - beta1) * lr, group["lr_ema"])
        group["step"], group["lr_ema"] = step, lr_ema
        group["skipped"] = group["skipped"] + (1 - kept)
        self.last_step_skipped = (1 - kept).float()  # read by the agent's fp16 skip count
        if not params:
            return
        dtype = params[0].dtype
        grads = [p.grad for p in params]
        if grad_scale is not None:
            grads = torch._foreach_div(grads, grad_scale.to(device, dtype))
        exp_avg = [self.state[p]["exp_avg"] for p in params]
        exp_avg_sq = [self.state[p]["exp_avg_sq"] for p in params]
        new_sq = torch._foreach_mul(exp_avg_sq, beta2)
        torch._foreach_addcmul_(new_sq, grads, grads, 1 - beta2)
        bias = (1 - beta2**step).to(dtype)  # 0 at n = 0: inf below, not kept then
        denom = torch._foreach_div(new_sq, bias)
        torch._foreach_sqrt_(denom)
        torch._foreach_add_(denom, group["eps"])
        normalised = torch._foreach_div(grads, denom)
        new_avg = torch._foreach_mul(exp_avg, beta1)
        torch._foreach_add_(new_avg, torch._foreach_mul(normalised, ((1 - beta1) * lr).to(dtype)))
        new_params = torch._foreach_sub(
            params, torch._foreach_mul(new_avg, (lr / lr_ema).to(dtype))
        )
        for old, new in zip(
            exp_avg_sq + exp_avg + params, new_sq + new_avg + new_params, strict=True
        ):
            old.copy_(torch.where(taken, new, old))


def device_scalar(value: float | Tensor, device: torch.device) -> Tensor:
    """A counter as a float64 0-dim tensor on `device`. A Python number or a CPU tensor (as a
    checkpoint loads it) is filled in on the device, so no host-to-device copy waits on it."""
    if isinstance(value, Tensor):
        if value.device == device:
            return value
        value = value.item()  # a CPU tensor: a host read, not a device one
    return torch.full((), float(value), dtype=torch.float64, device=device)
