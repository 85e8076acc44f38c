"""Benchmarks run with torch's default thread count (the root conftest pins tests to one)."""

from __future__ import annotations

import pytest
import torch

from tests.conftest import DEFAULT_THREADS


@pytest.fixture(autouse=True)
def default_threads():
    torch.set_num_threads(DEFAULT_THREADS)
    yield
    torch.set_num_threads(1)
