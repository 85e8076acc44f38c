"""Fixtures shared by all tests (helpers live in tests/helpers.py)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch

# One intra-op thread: tests measure properties, not speed, and OpenMP's spinning barriers make
# small ops many times slower when the cores are shared. Benchmarks restore the default.
DEFAULT_THREADS = torch.get_num_threads()
torch.set_num_threads(1)

from phbench import cpu_bf16  # noqa: E402
from tests.helpers import EnvInfo  # noqa: E402 - after the thread setting

# bf16 tests use the kernels a training run with the default `cpu_bf16=auto` would use here.
cpu_bf16.configure("auto")


@pytest.fixture(scope="session")
def walker_info() -> EnvInfo:
    return EnvInfo("walker_walk")


# The files whose module fixtures train real runs (smoke runs of every method, the reduced
# Table 1, the energy models) take most of the suite; they are collected first, so that `make
# test`'s workers (one file each at a time) start them at once instead of ending on one alone.
SLOW_FIRST = ("tests/smoke/", "tests/integration/")  # slowest first


def pytest_collection_modifyitems(config, items) -> None:
    def rank(item) -> int:
        return next(
            (i for i, prefix in enumerate(SLOW_FIRST) if item.nodeid.startswith(prefix)),
            len(SLOW_FIRST),
        )

    items.sort(key=rank)  # stable: the order within each group is kept
