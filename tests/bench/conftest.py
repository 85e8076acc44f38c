"""Benchmarks run with torch's default thread count (the root conftest pins tests to one),
or PHBENCH_BENCH_THREADS threads when set (e.g. 1 on a machine shared with a training run), and
with freed memory kept in the heap as phbench-train keeps it (`phbench.runtime`). Under
`--benchmark-disable` (`make test`) each case runs once as a test, on the tests' one thread:
OpenMP's spinning barriers made the tiny updates 10-30x slower with two threads on cores shared
with another process (a test worker or a training run)."""

from __future__ import annotations

import os

import pytest
import torch

from phbench.runtime import retain_freed_memory
from tests.conftest import DEFAULT_THREADS


@pytest.fixture(autouse=True)
def default_threads(request):
    retain_freed_memory()
    if request.config.getoption("benchmark_disable"):
        yield
        return
    torch.set_num_threads(int(os.environ.get("PHBENCH_BENCH_THREADS") or DEFAULT_THREADS))
    yield
    torch.set_num_threads(1)
