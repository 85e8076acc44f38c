"""The installed console scripts, and phbench-status on the fixture runs."""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.fixtures.runs import BUDGET, BUDGET_FRAMES, EPISODES, EXPERIMENT, final_return, make_runs

SCRIPTS = {ep.name: ep for ep in importlib.metadata.entry_points(group="console_scripts")}
OURS = sorted(
    name for name, ep in SCRIPTS.items() if ep.dist is not None and ep.dist.name == "phbench"
)


def installed(name: str) -> str:
    """The script pip installed beside this interpreter (the venv's bin/)."""
    path = Path(sys.executable).parent / name
    found = str(path) if path.exists() else shutil.which(name)
    assert found, f"{name} is not installed; pip install -e ."
    return found


def test_pyproject_scripts_are_the_installed_ones() -> None:
    import tomllib

    declared = tomllib.loads(Path(__file__).parents[2].joinpath("pyproject.toml").read_text())
    assert sorted(declared["project"]["scripts"]) == OURS == ["phbench-status", "phbench-train"]


@pytest.mark.parametrize("name", OURS)
def test_entry_point_loads_and_is_installed(name: str) -> None:
    """The function each console script calls imports (the failure of a script whose module is
    missing), and pip put the script beside this interpreter. phbench-status runs below;
    phbench-train's command runs in the smoke tests (`python -m phbench.train`)."""
    assert callable(SCRIPTS[name].load())
    assert os.access(installed(name), os.X_OK)


def test_installed_status_script_runs() -> None:
    proc = subprocess.run(
        [installed("phbench-status"), "--help"], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith("usage: phbench-status")


@pytest.fixture(scope="module")
def runs_root(tmp_path_factory) -> Path:
    root = make_runs(tmp_path_factory.mktemp("results") / "runs")
    tables = root.parent / "tables" / EXPERIMENT / BUDGET
    tables.mkdir(parents=True)
    (tables / "table1_returns.csv").write_text("method\n")
    return root


def report(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [installed("phbench-status"), *args], capture_output=True, text=True, timeout=600
    )


def test_status_of_a_complete_run(runs_root: Path) -> None:
    run = runs_root / EXPERIMENT / "r2dreamer" / "walker_walk" / "seed1"
    proc = report(str(run))
    assert proc.returncode == 0, proc.stderr
    fields = dict(line.split(None, 1) for line in proc.stdout.splitlines())
    assert fields["state"] == "complete"
    assert fields["frames"] == f"{BUDGET_FRAMES} / {BUDGET_FRAMES} (100%)"
    assert fields["updates"] == "250"
    expected = final_return("r2dreamer", "walker_walk", 1)  # the episodes are -5 and +5 around it
    assert fields["last"] == (
        f"eval  at {BUDGET_FRAMES} frames: mean return {expected:.1f} over {EPISODES} episodes"
    )
    tables = runs_root.parent / "tables" / EXPERIMENT / BUDGET
    assert fields["tables"] == f"{tables} (table1_returns.csv)"


def test_status_of_an_experiment_by_name(runs_root: Path) -> None:
    proc = report(EXPERIMENT, "--runs-root", str(runs_root))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    # 3 methods x 2 tasks x 2 seeds without dreamerv3/walker_walk, plus one hrssm cpu run.
    assert lines[0] == (
        f"experiment {runs_root / EXPERIMENT}: 11 runs "
        "(10 complete, 1 no checkpoint; 0 training now)"
    )
    incomplete = [line for line in lines if "no checkpoint" in line and "ph_dreamer" in line]
    assert len(incomplete) == 1 and "walker_walk" in incomplete[0]
    assert any(line.startswith(f"tables ({EXPERIMENT}, cpu): ") for line in lines)


def test_status_of_an_unknown_target_fails_in_one_line(runs_root: Path) -> None:
    proc = report("no_such_experiment", "--runs-root", str(runs_root))
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "'no_such_experiment' is neither a folder nor an experiment" in lines[0]
    assert f"experiments: {EXPERIMENT}" in lines[0]


def test_status_names_the_process_training_a_run(runs_root: Path) -> None:
    """A run whose run.lock a live process holds reads as training now, with that process; once
    the lock is released it reads as its state alone again."""
    from phbench.rundir.lock import acquire

    run = runs_root / EXPERIMENT / "ph_dreamer" / "walker_walk" / "seed1"  # the incomplete one
    with acquire(run):
        held = report(str(run))
    released = report(str(run))
    held_state = dict(line.split(None, 1) for line in held.stdout.splitlines())["state"]
    assert held_state.startswith(f"no checkpoint, training now (pid {os.getpid()} on ")
    after = dict(line.split(None, 1) for line in released.stdout.splitlines())["state"]
    assert after == "no checkpoint"


def test_status_tells_forks_apart_by_arm_and_fork_seed(runs_root: Path, tmp_path: Path) -> None:
    """Forks share their parent's method, task and seed: the experiment view adds a fork column
    (arm, fork seed, frame forked at; "-" for a run that is no fork) and the run view a line."""
    experiment = tmp_path / "paired"
    parent = runs_root / EXPERIMENT / "r2dreamer" / "walker_walk" / "seed0"
    shutil.copytree(parent, experiment / "r2dreamer" / "walker_walk" / "seed0")
    for arm, seed in (("frozen", 0), ("frozen", 1)):
        fork = experiment / "forks" / "r2dreamer" / "walker_walk" / "seed0" / arm / f"seed{seed}"
        shutil.copytree(parent, fork)
        config = fork / ".hydra" / "config.yaml"
        config.write_text(
            config.read_text()
            + f"fork:\n  parent: {parent}\n  frames: 500\n  seed: {seed}\n  arm: {arm}\n"
        )
    proc = report(str(experiment))
    assert proc.returncode == 0, proc.stderr
    header, *rows = proc.stdout.splitlines()[1:5]
    assert header.split()[4] == "fork" and len(rows) == 3
    forks = [row.split()[4:8] for row in rows]
    assert sorted(forks, key=str) == [
        ["-", "complete", "1000", "/"],
        ["frozen", "fork_seed0", "at", "500"],
        ["frozen", "fork_seed1", "at", "500"],
    ]
    one = report(
        str(experiment / "forks" / "r2dreamer" / "walker_walk" / "seed0" / "frozen" / "seed1")
    )
    fields = dict(line.split(None, 1) for line in one.stdout.splitlines())
    assert fields["fork"] == (
        f"arm frozen, fork seed 1, from the pair its parent kept at 500 env frames ({parent})"
    )
    plain = report(str(parent))
    assert "fork" not in dict(line.split(None, 1) for line in plain.stdout.splitlines())
    listed = report(EXPERIMENT, "--runs-root", str(runs_root)).stdout.splitlines()[1]
    assert "fork" not in listed.split()  # no fork in the experiment: no column
