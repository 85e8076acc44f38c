"""Uint8 sequence replay with one FIFO stream per env (docs/backbone.md §2).

A stored step of stream i at position t holds: the observation at t (image, reward on arriving,
flags, physics probes), the action chosen after seeing it (zero after `is_last`), and the
posterior latent after seeing it (refreshed by training, see `write_latents`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

LATENT_KEYS = ("deter", "stoch")


class Replay:
    """Per-env ring buffers of steps; samples windows of consecutive steps of one stream.

    `capacity` counts transitions over all streams. Arrays grow by doubling up to the per-stream
    capacity, so a short run does not allocate the paper budget's memory.
    """

    def __init__(self, num_envs: int, capacity: int, seed: int = 0) -> None:
        self.num_envs = num_envs
        self.stream_capacity = max(1, capacity // num_envs)
        self.rng = np.random.default_rng(seed)
        self.arrays: list[dict[str, np.ndarray]] = [{} for _ in range(num_envs)]
        self.total = np.zeros(num_envs, dtype=np.int64)  # steps ever added per stream

    # -- writing -----------------------------------------------------------------------------
    def add(self, step: dict[str, np.ndarray]) -> None:
        """Append one step to every stream. Shapes: each value (num_envs, ...)."""
        for i in range(self.num_envs):
            arrays = self.arrays[i]
            size = self._reserve(i, step)
            slot = self.total[i] % size
            for key, value in step.items():
                arrays[key][slot] = value[i]
            self.total[i] += 1

    def _reserve(self, i: int, step: dict[str, np.ndarray]) -> int:
        arrays = self.arrays[i]
        if not arrays:
            size = min(self.stream_capacity, 1024)
            for key, value in step.items():
                arrays[key] = np.zeros((size, *value.shape[1:]), dtype=value.dtype)
            return size
        size = len(next(iter(arrays.values())))
        if self.total[i] == size and size < self.stream_capacity:
            new_size = min(self.stream_capacity, 2 * size)
            for key, value in arrays.items():
                grown = np.zeros((new_size, *value.shape[1:]), dtype=value.dtype)
                grown[:size] = value  # not yet wrapped: logical order == physical order
                arrays[key] = grown
            size = new_size
        return size

    def write_latents(
        self, env_index: np.ndarray, positions: np.ndarray, latents: dict[str, np.ndarray]
    ) -> None:
        """Overwrite stored latents at (stream, position) with fresher posteriors.

        Shapes: env_index (B,), positions (B, T) logical positions, latents[key] (B, T, ...).
        Positions already evicted by the FIFO are skipped.
        """
        for b, i in enumerate(env_index):
            size = len(self.arrays[i]["deter"])
            pos = positions[b]
            alive = pos >= self.total[i] - size
            for key in LATENT_KEYS:
                self.arrays[i][key][pos[alive] % size] = latents[key][b][alive]

    def close_open_episodes(self) -> None:
        """Mark each stream's last stored step as the end of its episode (a truncation:
        `is_last` without `is_terminal`, action zeroed as after any `is_last`).

        Used on resume: the interrupted episode's successor observation was never stored and the
        envs restart with new episodes, so without this the replay value loss would bootstrap
        from the old episode into the next one.
        """
        for i in range(self.num_envs):
            if self.total[i] == 0:
                continue
            arrays = self.arrays[i]
            slot = (self.total[i] - 1) % len(arrays["is_last"])
            if not arrays["is_last"][slot]:
                arrays["is_last"][slot] = True
                arrays["action"][slot] = 0

    # -- reading -----------------------------------------------------------------------------
    def can_sample(self, length: int) -> bool:
        return bool(self.num_envs) and bool((self.total >= length + 1).all())

    def __len__(self) -> int:
        return int(np.minimum(self.total, self.stream_capacity).sum())

    def sample(self, batch_size: int, length: int) -> dict[str, np.ndarray]:
        """`batch_size` windows of `length` consecutive steps, each from a random stream at a
        uniformly random start (windows may cross episode boundaries; the RSSM resets at
        `is_first`). Returns arrays (B, length, ...) plus env_index (B,) and start (B,)."""
        streams = self.rng.integers(0, self.num_envs, batch_size)
        out: dict[str, list[np.ndarray]] = {}
        starts = np.empty(batch_size, dtype=np.int64)
        for b, i in enumerate(streams):
            size = len(self.arrays[i]["deter"])
            oldest = max(0, self.total[i] - size)
            start = self.rng.integers(oldest, self.total[i] - length + 1)
            idx = np.arange(start, start + length) % size
            starts[b] = start
            for key, value in self.arrays[i].items():
                out.setdefault(key, []).append(value[idx])
        batch = {key: np.stack(values) for key, values in out.items()}
        batch["env_index"] = streams.astype(np.int64)
        batch["start"] = starts
        return batch

    # -- snapshots ---------------------------------------------------------------------------
    def save(self, path: Path) -> None:
        """Write the whole buffer to `path` (.npz) atomically."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        rng_state = json.dumps(self.rng.bit_generator.state).encode()
        payload = {"total": self.total, "rng": np.frombuffer(rng_state, dtype=np.uint8)}
        for i, arrays in enumerate(self.arrays):
            for key, value in arrays.items():
                payload[f"{i}/{key}"] = value
        with open(tmp, "wb") as handle:
            np.savez(handle, **payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)

    def load(self, path: Path) -> None:
        """Restore a buffer written by `save`; raises ValueError naming the file if unreadable."""
        try:
            with np.load(path) as data:
                total = data["total"]
                if len(total) != self.num_envs:
                    raise ValueError(
                        f"snapshot has {len(total)} streams, this run uses {self.num_envs}"
                    )
                arrays: list[dict[str, np.ndarray]] = [{} for _ in range(self.num_envs)]
                for key in data.files:
                    if "/" in key:
                        i, name = key.split("/", 1)
                        arrays[int(i)][name] = data[key]
                state = json.loads(bytes(data["rng"]).decode())
        except (OSError, KeyError, ValueError, EOFError) as error:
            raise ValueError(f"corrupt replay snapshot {path}: {error}") from error
        self.total, self.arrays = total.astype(np.int64), arrays
        self.rng.bit_generator.state = state
