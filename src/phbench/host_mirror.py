"""Counters and flags that an update branches on, kept as buffers and mirrored on the host.

A module's step counters and switches (the env-frame clock, a calibration counter, a freeze
flag) must be buffers, so that checkpoints keep them and `.to(device)` moves them. Reading a
CUDA buffer in Python (`int(self.updates)`) waits for every queued kernel, though, and an update
reads them to decide what to compute. `HostMirroredBuffers` keeps a Python copy of each such
buffer: reads take the copy, writes go to both, and the copies are refreshed from the buffers
whenever the buffers may have changed behind them (a loaded state dict, a restored snapshot).
"""

from __future__ import annotations

import torch
from torch import nn


class HostMirroredBuffers(nn.Module):
    """An `nn.Module` with 0-dim integer or bool buffers mirrored as Python values.

    `register_mirrored(name, value, dtype)` creates the buffer, `host(name)` reads the copy,
    `set_mirrored(name, value)` writes both. Never write such a buffer in place otherwise.
    """

    def register_mirrored(self, name: str, value: int | bool, dtype: torch.dtype) -> None:
        if "_host_values" not in self.__dict__:
            self._host_values: dict[str, int | bool] = {}
            self.register_load_state_dict_post_hook(HostMirroredBuffers._after_load)
        self.register_buffer(name, torch.tensor(value, dtype=dtype))
        self._host_values[name] = value

    def host(self, name: str) -> int | bool:
        return self._host_values[name]

    def set_mirrored(self, name: str, value: int | bool) -> None:
        getattr(self, name).fill_(value)
        self._host_values[name] = value

    def refresh_host_copies(self) -> None:
        """Read every mirrored buffer back (one device read each; not for inside an update)."""
        for name in self._host_values:
            self._host_values[name] = getattr(self, name).item()

    @staticmethod
    def _after_load(module: HostMirroredBuffers, incompatible_keys) -> None:
        module.refresh_host_copies()


def refresh_all_host_copies(root: nn.Module) -> None:
    """`refresh_host_copies` of every mirroring module in `root` (itself included)."""
    for module in root.modules():
        if isinstance(module, HostMirroredBuffers):
            module.refresh_host_copies()
