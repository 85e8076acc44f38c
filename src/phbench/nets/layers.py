"""Linear/conv building blocks of the backbone (docs/backbone.md §4).

Every weight uses the backbone initialisation: truncated normal with std 1.1368 / sqrt(fan_in),
truncated at +-2 std (1.1368 undoes the variance lost by truncation), biases zero, norm scales 1.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import torch
from torch import Tensor, nn

TRUNC_STD_FACTOR = 1.1368


def trunc_normal_(weight: Tensor, fan_in: int, scale: float = 1.0) -> None:
    """Fill `weight` in place with the backbone's truncated normal, times `scale` (outscale)."""
    std = TRUNC_STD_FACTOR / math.sqrt(fan_in)
    with torch.no_grad():
        nn.init.trunc_normal_(weight, 0.0, std, -2 * std, 2 * std)
        weight.mul_(scale)


def init_backbone_(module: nn.Module) -> None:
    """Apply the backbone init to every Linear/Conv2d/BlockLinear below `module`."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear | nn.Conv2d):
            trunc_normal_(layer.weight, nn.init._calculate_correct_fan(layer.weight, "fan_in"))
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)
        elif isinstance(layer, BlockLinear):
            layer.reset_parameters()


class RMSNorm(nn.Module):
    """RMS normalisation over the last dim with a learned scale (kept in fp32 under autocast)."""

    def __init__(self, dim: int, eps: float = 1e-4) -> None:
        super().__init__()
        self.eps = eps
        self.scale = nn.Parameter(torch.ones(dim))

    def forward(self, x: Tensor) -> Tensor:
        dtype = x.dtype
        x = x.float()
        x = x * torch.rsqrt(x.square().mean(-1, keepdim=True) + self.eps)
        return (x * self.scale).to(dtype)


def channel_rms_norm(x: Tensor, scale: Tensor, eps: float) -> Tensor:
    """RMSNorm over dim 1, statistic and scaling in fp32. Shapes: x (N, C, H, W), scale (C,)."""
    dtype = x.dtype
    x = x.float()
    x = x * torch.rsqrt(x.square().mean(1, keepdim=True) + eps)
    return (x * scale[:, None, None]).to(dtype)


@functools.cache
def compiled_channel_rms_norm() -> Callable[[Tensor, Tensor, float], Tensor]:
    """`channel_rms_norm` as one fused torch.compile kernel (forward and backward).

    Eagerly it is five memory-bound passes over the encoder's largest maps, each with a dtype
    cast under bf16 autocast, and costs more than the first stage's convolution; fused it is
    ~5x faster on CPU (tests/bench). `dynamic=True`: one kernel for every stage and batch shape.

    Grad mode, dtype and size-1 dimensions still add variants (training, acting on one env,
    evaluation, PH-Dreamer's frozen stage 2 under no_grad): past Dynamo's default limit of 8,
    the ones after were served by the eager norm for the rest of the run, so the limit is
    raised for the process.
    """
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 64)
    return torch.compile(channel_rms_norm, dynamic=True)


class ChannelRMSNorm(RMSNorm):
    """RMSNorm over the channel dim of (N, C, H, W) feature maps.

    `compiled` (set by `compile_channel_norms`) picks the fused kernel; same function either way.
    """

    compiled = False

    def forward(self, x: Tensor) -> Tensor:
        if not self.compiled:
            return channel_rms_norm(x, self.scale, self.eps)
        try:
            return compiled_channel_rms_norm()(x, self.scale, self.eps)
        except torch._dynamo.exc.BackendCompilerFailed as error:
            raise RuntimeError(
                f"torch.compile could not build the fused channel norm ({error.__class__.__name__}:"
                f" {str(error).splitlines()[0]}); it needs a C++ compiler on CPU or Triton on "
                "CUDA. Run with compile_norms=false to use the eager norm."
            ) from error


def compile_channel_norms(module: nn.Module) -> int:
    """Switch every ChannelRMSNorm below `module` to the fused kernel; returns how many."""
    norms = [m for m in module.modules() if isinstance(m, ChannelRMSNorm)]
    for norm in norms:
        norm.compiled = True
    return len(norms)


class BlockLinear(nn.Module):
    """G independent linear maps on G equal slices of the input (no cross-block weights).

    Shapes: x (..., I) -> (..., O); block g maps x[..., g*I/G:(g+1)*I/G] to out[..., g*O/G:...].
    """

    def __init__(self, in_features: int, out_features: int, blocks: int, bias: bool = True):
        super().__init__()
        assert in_features % blocks == 0 and out_features % blocks == 0, (in_features, blocks)
        self.blocks = blocks
        self.in_features, self.out_features = in_features, out_features
        # (G, I/G, O/G) so the forward is one batched matmul over blocks.
        self.weight = nn.Parameter(
            torch.empty(blocks, in_features // blocks, out_features // blocks)
        )
        self.bias = nn.Parameter(torch.zeros(out_features)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # docs/backbone.md §4: the reference stores (O/G, I/G, G), whose PyTorch fan-in is
        # I/G * G = I (not the I/G inputs a unit actually sees); we match that init scale.
        trunc_normal_(self.weight, self.in_features)
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    def block_major(self, x: Tensor) -> Tensor:
        """(N, I) -> (G, N, O/G): block g's outputs with the bias (added inside the matmul),
        in the layout the matmul makes them (`forward` adds the bias after the matmul)."""
        x = x.reshape(-1, self.blocks, self.in_features // self.blocks).transpose(0, 1)
        weight = self.weight.to(x.dtype)
        if self.bias is None:
            return torch.bmm(x, weight)
        bias = self.bias.to(x.dtype).reshape(self.blocks, 1, -1)
        return torch.baddbmm(bias, x, weight)

    def forward(self, x: Tensor) -> Tensor:
        lead = x.shape[:-1]
        x = x.reshape(-1, self.blocks, self.in_features // self.blocks).transpose(
            0, 1
        )  # (G, N, I/G)
        out = torch.bmm(x, self.weight.to(x.dtype)).transpose(0, 1)  # (N, G, O/G)
        out = out.reshape(*lead, self.out_features)
        return out + self.bias.to(out.dtype) if self.bias is not None else out


class MLP(nn.Module):
    """`layers` x (Linear -> RMSNorm -> SiLU), then an optional output Linear scaled by outscale."""

    def __init__(
        self,
        in_dim: int,
        units: int,
        layers: int,
        out_dim: int | None = None,
        outscale: float = 1.0,
    ) -> None:
        super().__init__()
        blocks: list[nn.Module] = []
        dim = in_dim
        for _ in range(layers):
            blocks += [nn.Linear(dim, units), RMSNorm(units), nn.SiLU()]
            dim = units
        self.body = nn.Sequential(*blocks)
        init_backbone_(self.body)
        self.out = None
        if out_dim is not None:
            self.out = nn.Linear(dim, out_dim)
            trunc_normal_(self.out.weight, dim, scale=outscale)
            nn.init.zeros_(self.out.bias)
        self.out_dim = out_dim if out_dim is not None else dim

    def forward(self, x: Tensor) -> Tensor:
        x = self.body(x)
        return self.out(x) if self.out is not None else x


def silu_norm_linear(in_dim: int, out_dim: int) -> nn.Sequential:
    """One MLP block (Linear -> RMSNorm -> SiLU) with the backbone init."""
    block = nn.Sequential(nn.Linear(in_dim, out_dim), RMSNorm(out_dim), nn.SiLU())
    init_backbone_(block)
    return block


@torch.no_grad()
def ema_update_(target: nn.Module, source: nn.Module, fraction: float) -> None:
    """theta_target <- fraction * theta_source + (1 - fraction) * theta_target, in place.

    Used for every slow copy: the slow critic, DreamerPro's EMA encoder, HRSSM's target branch.
    """
    torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), fraction)
