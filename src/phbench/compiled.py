"""The update's losses and their gradients through torch.compile (reproduce/gpu_check.py).

`compile_update(agent, device)` replaces the agent's `update_losses` (world-model pass, every
loss, imagination; WorldModelAgent) by its torch.compile'd version, so the forward and, through
AOTAutograd, the backward of every method run as compiled graphs without per-method code. The
optimiser step, AGC and logging stay eager. What is computed does not change: random ops draw
from PyTorch's own generator as they do eagerly (`fallback_random`), so a compiled run sees the
same samples; values differ from eager only by the rounding of fused kernels.

On CUDA the graphs are captured as CUDA graphs (`mode="reduce-overhead"`): one launch per graph
instead of one per op. A captured graph's outputs live in memory that its next replay
overwrites, so the returned tensors are cloned before the update uses them.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from phbench.nets.rssm import State


def compile_mode(device_type: str) -> str:
    return "reduce-overhead" if device_type == "cuda" else "default"


def _cloned(out: tuple[dict[str, Tensor], dict[str, Tensor], State]):
    losses, metrics, start = out
    return (
        {k: v.clone() for k, v in losses.items()},
        {k: v.clone() if isinstance(v, Tensor) else v for k, v in metrics.items()},
        State(start.deter.clone(), start.stoch.clone()),
    )


def compile_update(agent: torch.nn.Module, device_type: str) -> Callable:
    """Compile `agent.update_losses` in place (compilation happens at the first update);
    returns the compiled function. `device_type`: "cpu" or "cuda"."""
    import torch._inductor.config as inductor_config

    inductor_config.fallback_random = True  # the eager generator's numbers, not Inductor's
    eager = agent.update_losses
    compiled = torch.compile(eager, mode=compile_mode(device_type))
    if device_type == "cuda":

        def update_losses(batch):
            torch.compiler.cudagraph_mark_step_begin()
            return _cloned(compiled(batch))

    else:
        update_losses = compiled
    agent.update_losses = update_losses
    return update_losses
