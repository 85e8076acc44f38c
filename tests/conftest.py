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
