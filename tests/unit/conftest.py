"""Fixtures shared by the reporting tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.fixtures import runs as fixture


@pytest.fixture(scope="module")
def runs_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The synthetic run records of tests/fixtures/runs.py, built once per test module."""
    return fixture.make_runs(tmp_path_factory.mktemp("runs"))
