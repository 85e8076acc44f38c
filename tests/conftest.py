"""Fixtures shared by all tests (helpers live in tests/helpers.py)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from tests.helpers import EnvInfo


@pytest.fixture(scope="session")
def walker_info() -> EnvInfo:
    return EnvInfo("walker_walk")
