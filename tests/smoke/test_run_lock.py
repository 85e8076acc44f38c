"""One process per run folder (phbench.rundir.lock): a second trainer is refused while the
first lives; the lock of a process killed with SIGKILL is taken over."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from phbench.rundir import lock
from phbench.rundir.lock import LOCK_FILE, RunLocked, acquire
from tests.helpers import REPO
from tests.smoke.test_train_cli import train_command

HOLD = (
    "import sys, time\n"
    "from phbench.rundir.lock import acquire\n"
    "lock = acquire(sys.argv[1])\n"
    "print('locked', flush=True)\n"
    "time.sleep(600)\n"
)


def start_holder(run_dir: Path) -> subprocess.Popen:
    """A process that takes the lock and keeps it until killed."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(run_dir)], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_lock_names_its_holder_and_refuses_a_second_process(tmp_path: Path) -> None:
    holder = start_holder(tmp_path)
    try:
        info = json.loads((tmp_path / LOCK_FILE).read_text())
        assert info["pid"] == holder.pid and info["host"] == socket.gethostname()
        with pytest.raises(RunLocked) as refused:
            acquire(tmp_path)
        assert str(tmp_path) in str(refused.value)
        assert f"process {holder.pid} on {socket.gethostname()}" in str(refused.value)
        assert lock.holder(tmp_path) == info  # read from /proc/locks, no lock taken
    finally:
        holder.kill()
        holder.wait()


def test_lock_of_a_killed_process_is_taken_over(tmp_path: Path) -> None:
    holder = start_holder(tmp_path)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert not lock.holder(tmp_path)  # its details are still in the file, its flock died with it
    with acquire(tmp_path) as taken:
        assert taken.previous["pid"] == holder.pid  # the dead holder, reported
        assert json.loads((tmp_path / LOCK_FILE).read_text())["pid"] == os.getpid()
        with pytest.raises(RunLocked):  # held again: by this process now
            acquire(tmp_path)
    assert not (tmp_path / LOCK_FILE).exists()  # a clean release removes the file
    assert lock.holder(tmp_path) is None
    with acquire(tmp_path) as taken:
        assert taken.previous is None  # nothing to take over after a clean release


@pytest.mark.slow
def test_second_phbench_train_on_a_live_run_is_refused_at_once(tmp_path: Path) -> None:
    """The second launch of the same job (say a SLURM requeue while the first still runs)
    exits naming the folder and the first process, and writes nothing there."""
    run_dir = tmp_path / "run"
    overrides = ["method=r2dreamer", "env.task=walker_walk"]
    first = subprocess.Popen(
        train_command(run_dir, *overrides), cwd=REPO, stdout=subprocess.DEVNULL, text=True
    )
    try:
        deadline = time.time() + 300
        while not (run_dir / "manifest.json").exists() and time.time() < deadline:
            assert first.poll() is None, "the first run ended early"
            time.sleep(0.1)
        manifest = (run_dir / "manifest.json").read_bytes()
        second = subprocess.run(
            train_command(run_dir, *overrides),
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert first.poll() is None  # still training: the refusal was not a wait
        assert second.returncode == 1
        (line,) = second.stderr.strip().splitlines()
        assert str(run_dir) in line and f"process {first.pid} on " in line, line
        assert (run_dir / "manifest.json").read_bytes() == manifest  # not rewritten
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    if (run_dir / "eval.csv").exists():
        evals = pd.read_csv(run_dir / "eval.csv")
        assert not evals.duplicated(["env_frames", "episode"]).any()
    # the killed trainer's lock is free and says who held it
    with acquire(run_dir) as taken:
        assert taken.previous["pid"] == first.pid
