"""`make gpu-check`: one clear line without CUDA; with DEVICE=cpu the same checks run on CPU.

The CPU run here covers two methods (one of them PH-Dreamer, whose update has the most hooks),
eager only, with no real run: compiling a whole update takes longer on a shared 2-core CPU than
the suite allows, and the smoke tests already train real runs.
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys

import pytest
import torch

from tests.helpers import REPO

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}


def make_command(*args: str) -> list[str]:
    """The command `make gpu-check <args>` runs (its last line under `make -n`)."""
    # Under `make test` the parent make's flags (e.g. -w, "Entering directory" lines) would
    # reach this make through the environment.
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    shown = subprocess.run(
        ["make", "--no-print-directory", "-n", "gpu-check", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
        env=env,
    )
    command = shlex.split(shown.stdout.strip().splitlines()[-1])
    assert command[:2] == [".venv/bin/python", "reproduce/gpu_check.py"], command
    return [sys.executable, *command[1:]]


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the host without CUDA")
def test_without_cuda_fails_at_once_in_one_line() -> None:
    done = subprocess.run(make_command(), cwd=REPO, capture_output=True, text=True, env=ENV)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gpu-check: no CUDA device"), done.stderr
    assert "DEVICE=cpu" in lines[0]
    assert done.stdout == ""


def test_cpu_path_times_each_method() -> None:
    args = "--methods r2dreamer,ph_dreamer --modes eager --updates 2 --run-frames 0"
    command = make_command("DEVICE=cpu", f"ARGS={args}")
    assert command[2:4] == ["--device", "cpu"]
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, env=ENV, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = [line.split("|")[1:-1] for line in done.stdout.splitlines() if line.startswith("| ")]
    assert [r[0].strip() for r in rows] == ["method", "r2dreamer", "ph_dreamer"]
    for _, mode, update, first, peak in rows[1:]:
        assert mode.strip() == "eager"
        assert min(float(update), float(first), float(peak)) > 0


def test_bad_option_is_refused_naming_valid_choices() -> None:
    command = make_command("DEVICE=cpu", "ARGS=--methods nosuch")
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, env=ENV)
    assert done.returncode == 2
    assert "unknown method ['nosuch']; valid: " in done.stderr and "r2dreamer" in done.stderr
