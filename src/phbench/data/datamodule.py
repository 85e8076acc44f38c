"""Lightning data module: an endless stream of replay batches, sampled in the main process."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset

from phbench.batch import Batch
from phbench.data.replay import Replay
from phbench.nets.rssm import State


def to_batch(window: dict[str, np.ndarray], classes: int) -> Batch:
    """Split sampled windows of T+1 steps into context (w = 0) and batch steps (docs/backbone.md
    §2).

    Shapes: window[key] (B, T+1, ...) -> Batch with (B, T, ...) fields.
    """
    stoch_index = torch.from_numpy(window["stoch"][:, 0].astype(np.int64))  # (B, S) class ids
    init = State(
        torch.from_numpy(window["deter"][:, 0].astype(np.float32)),
        torch.nn.functional.one_hot(stoch_index, classes).float(),
    )
    return Batch(
        image=torch.from_numpy(window["image"][:, 1:]),
        # The action stored at w was chosen after seeing w, so it led to w + 1: batch step t
        # gets the action of window step t.
        action=torch.from_numpy(window["action"][:, :-1]),
        reward=torch.from_numpy(window["reward"][:, 1:]),
        is_first=torch.from_numpy(window["is_first"][:, 1:]),
        is_last=torch.from_numpy(window["is_last"][:, 1:]),
        is_terminal=torch.from_numpy(window["is_terminal"][:, 1:]),
        qpos=torch.from_numpy(window["qpos"]),
        energy=torch.from_numpy(window["energy"]),
        init=init,
        env_index=torch.from_numpy(window["env_index"]),
        start=torch.from_numpy(window["start"]),
    )


class ReplayStream(IterableDataset):
    """Yields `Batch`es forever; `before_sample` lets the online loop fill the replay first."""

    def __init__(
        self,
        replay: Replay,
        batch_size: int,
        batch_length: int,
        classes: int,
        before_sample: Callable[[], None],
    ) -> None:
        super().__init__()
        self.replay, self.batch_size, self.batch_length = replay, batch_size, batch_length
        self.classes, self.before_sample = classes, before_sample

    def __iter__(self) -> Iterator[Batch]:
        while True:
            self.before_sample()
            window = self.replay.sample(self.batch_size, self.batch_length + 1)
            yield to_batch(window, self.classes)


class ReplayDataModule(L.LightningDataModule):
    """The stream as a DataLoader; `pin_memory` (for a CUDA device) page-locks each batch."""

    def __init__(self, stream: ReplayStream, pin_memory: bool = False) -> None:
        super().__init__()
        self.stream, self.pin_memory = stream, pin_memory

    def train_dataloader(self) -> DataLoader:
        return DataLoader(self.stream, batch_size=None, num_workers=0, pin_memory=self.pin_memory)
