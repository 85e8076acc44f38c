"""The replay batch every method trains on (docs/backbone.md §2 alignment)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from phbench.nets.rssm import State


@dataclass
class Batch:
    """B windows of T+1 consecutive replay steps; window step 0 is context only.

    ```
    window index w:   0          1          2      ...   T
    batch step t:     (context)  0          1            T-1
    image[:, t]     = observation of window step t+1
    action[:, t]    = the action that led to image[:, t] (chosen after window step t)
    qpos[:, w], energy[:, w] cover the whole window, context included (q histories)
    init            = the latent stored at window step 0
    ```

    Shapes: image (B, T, C, H, W) uint8; action (B, T, A); reward, is_first, is_last,
    is_terminal (B, T); qpos (B, T+1, nq); energy (B, T+1, 2) (potential, kinetic, joules);
    init State (B, D), (B, S, K); env_index, start (B,) int64 (stream and position of w = 0).
    """

    image: Tensor
    action: Tensor
    reward: Tensor
    is_first: Tensor
    is_last: Tensor
    is_terminal: Tensor
    qpos: Tensor
    energy: Tensor
    init: State
    env_index: Tensor
    start: Tensor

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.reward.shape)

    def map(self, fn: Callable[[Tensor], Tensor]) -> Batch:
        """A batch of `fn(tensor)` for every tensor, the initial latent's included."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values["init"] = State(fn(self.init.deter), fn(self.init.stoch))
        return Batch(**{k: v if k == "init" else fn(v) for k, v in values.items()})

    def pin_memory(self) -> Batch:
        """Page-locked copies (DataLoader(pin_memory=True) calls this), so that the copy to
        the GPU can run asynchronously (`non_blocking`, as Lightning moves batches)."""
        return self.map(Tensor.pin_memory)


def random_batch(agent, env, B: int = 4, T: int = 16, seed: int = 0) -> Batch:
    """A replay-shaped batch of random content for `agent` on `env` (an env or anything with its
    `obs_shape`, `act_dim`, `nq`): one episode start, at t=5 of sequence 0. For tests, benchmarks
    and the GPU check; the same seed gives the same batch."""
    g = torch.Generator().manual_seed(seed)
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[0, 5] = True
    qpos = torch.randn(B, T + 1, env.nq, generator=g) * 0.3
    return Batch(
        image=torch.randint(0, 256, (B, T, *env.obs_shape), dtype=torch.uint8, generator=g),
        action=torch.rand(B, T, env.act_dim, generator=g) * 2 - 1,
        reward=torch.rand(B, T, generator=g),
        is_first=is_first,
        is_last=torch.zeros(B, T, dtype=torch.bool),
        is_terminal=torch.zeros(B, T, dtype=torch.bool),
        qpos=qpos,
        energy=torch.rand(B, T + 1, 2, generator=g) * 10,
        init=agent.dynamics.initial(B),
        env_index=torch.zeros(B, dtype=torch.long),
        start=torch.zeros(B, dtype=torch.long),
    )
