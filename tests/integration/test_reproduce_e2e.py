"""`make table1 BUDGET=smoke` on a reduced grid: sweep -> records -> scores, table, figure, probes.

Two methods x two tasks x one seed (configs/experiment/ci_smoke.yaml) through the
submitit_local launcher, with the smoke budget cut further so the whole test takes minutes on two
cores; one run, removed, is trained again by the default launcher (one local job per run).
Everything is written below tmp_path (the runs root is the sweep's hydra.sweep.dir).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.scripts import load_script

REPO = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
METHODS = ("r2dreamer", "dreamerv3")
TASKS = ("cheetah_run", "walker_walk")
# 100 agent steps of training with about a dozen updates, episodes of 30 agent steps,
# evaluations at 0 and at the end.
TINY = (
    "budget.env_frames=200",
    "env.time_limit=60",
    "budget.eval_every_frames=200",
    "budget.checkpoint_every_frames=200",
    "train.train_ratio=8",
)
RUN_FILES = {
    ".hydra",
    "checkpoints",
    "eval.csv",
    "eval_episode.gif",  # the final evaluation's first episode
    "manifest.json",
    "probes.npz",
    "scores",  # the compact scores the run writes when it completes
    "summary.json",
    "train.csv",
}


def _script(name: str, *args: str | Path, timeout: int = 900) -> str:
    # Four jobs share two cores: one torch thread each avoids oversubscription, which slows
    # the small ops of tiny models many times over.
    env = os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [PYTHON, str(REPO / "reproduce" / f"{name}.py"), *map(str, args)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The reduced Table 1 trained once through submitit_local; both tests read its records."""
    root = tmp_path_factory.mktemp("e2e")
    runs, tables, scores = root / "runs", root / "tables", root / "scores"
    common = [
        "--experiment",
        "ci_smoke",
        "--budget",
        "smoke",
        "--runs-root",
        runs,
        "--scores-dir",
        scores,
        "--reference",
        REPO / "results" / "reference",
    ]
    out = _script("table1", *common, "--launcher", "submitit_local", "--out", tables, *TINY)
    return dict(root=root, runs=runs, tables=tables, scores=scores, common=common, out=out)


@pytest.mark.slow
def test_reduced_table1_through_submitit_local(swept: dict) -> None:
    runs, tables, scores, common = (swept[k] for k in ("runs", "tables", "scores", "common"))
    assert "4 of 4 runs to train" in swept["out"]

    # Each job wrote only its own folder; submitit's logs sit beside them, in .submitit.
    sweep_dir = runs / "ci_smoke"
    assert {p.name for p in sweep_dir.iterdir()} <= {*METHODS, ".submitit", "multirun.yaml"}
    assert (sweep_dir / ".submitit").is_dir()
    for method in METHODS:
        assert sorted(p.name for p in (sweep_dir / method).iterdir()) == sorted(TASKS)
        for task in TASKS:
            run = sweep_dir / method / task / "seed0"
            assert (run / "summary.json").exists() and (run / "checkpoints" / "last.ckpt").exists()
            extra = {p.name for p in run.iterdir()} - RUN_FILES
            assert all(name.endswith(".log") for name in extra), extra  # Hydra's job log only

    # The table has every cell of the grid, states its budget, and the paper rows are there.
    table = pd.read_csv(tables / "table1_returns.csv", comment="#", dtype=str)
    ours = table[table["statistic"] == "ours: best of seeds (the paper's statistic)"]
    assert len(ours) == len(METHODS)
    for column in ("Cheetah-Run", "Walker-W"):
        assert ours[column].str.fullmatch(r"-?\d+\.\d").all(), ours[column]
    tex = (tables / "table1_returns.tex").read_text()
    assert "smoke" in tex and "R2-Dreamer" in tex and "DreamerV3" in tex
    assert "NOT the paper's protocol" in tex

    # Compact scores, one folder per run, equal to what each run wrote itself at completion.
    for method in METHODS:
        for task in TASKS:
            folder = scores / "ci_smoke" / "smoke" / method / task / "seed0"
            own = sweep_dir / method / task / "seed0" / "scores"
            for name in ("score.json", "evaluations.csv", "probes.npz"):
                assert (folder / name).read_bytes() == (own / name).read_bytes(), name
            frame = pd.read_csv(folder / "evaluations.csv")
            assert set(frame["env_frames"]) == {0, 200}
            assert not frame.duplicated(["env_frames", "episode"]).any()

    # The default launcher trains a missing run as one job, in the folder the multirun gave it.
    lost = sweep_dir / METHODS[1] / TASKS[1] / "seed0"
    shutil.rmtree(lost)
    local = _script("table1", *common, "--out", tables, *TINY)
    assert "1 of 4 runs to train or resume" in local
    assert (lost / "summary.json").exists() and (lost / "checkpoints" / "last.ckpt").exists()
    assert all(name.endswith(".log") for name in {p.name for p in lost.iterdir()} - RUN_FILES)
    assert [p.name for p in (sweep_dir / "logs").iterdir()] == [
        f"{METHODS[1]}_{TASKS[1]}_seed0.log"
    ]

    # Relaunching a finished sweep trains nothing.
    again = _script("table1", *common, "--out", tables, *TINY, timeout=120)
    assert "nothing to train" in again

    figures = swept["root"] / "figures"
    _script("figures", *common, "--no-run", "--out", figures, timeout=300)
    assert (figures / "learning_curves.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_shared_probe_trajectories_feed_every_model(swept: dict) -> None:
    """docs/metrics.md §3 on real checkpoints: one fixture per task, the same inputs to each."""
    sweep_dir = swept["runs"] / "ci_smoke"
    phase_trajectories = load_script("phase_trajectories")
    written = phase_trajectories.build(sweep_dir, ["walker_walk"], episodes=2, max_steps=20)
    source, *probed = written["walker_walk"]
    assert source == sweep_dir / "probe_trajectories" / "walker_walk.npz"
    assert sorted(p.parent.parent.parent.name for p in probed) == sorted(METHODS)
    with np.load(source) as fixture:
        assert fixture["image"].shape[:2] == (2, 21) and fixture["image"].dtype == np.uint8
        assert fixture["is_first"][:, 0].all() and not fixture["is_first"][:, 1:].any()
        assert (fixture["action"][:, -1] == 0).all()
    states = {}
    for path in probed:
        with np.load(path) as probes:
            states[path.parent.parent.parent.name] = probes["deter_phys"]
            assert str(probes["trajectories_sha256"]) == _sha(source)
    for array in states.values():
        assert array.shape == (2, 21, 16) and np.isfinite(array).all()  # tiny model: D/4 = 16
    assert not np.allclose(states["r2dreamer"], states["dreamerv3"])
    # Up-to-date files are kept; a forced rebuild from the same fixture gives the same states.
    mtime = probed[0].stat().st_mtime
    assert (
        phase_trajectories.build(sweep_dir, ["walker_walk"])["walker_walk"][1].stat().st_mtime
        == mtime
    )
    from phbench import probes as probe_lib

    probe_lib.probe_run(probed[0].parent, source, force=True)
    with np.load(probed[0]) as again:
        np.testing.assert_array_equal(
            again["deter_phys"], states[probed[0].parent.parent.parent.name]
        )


def _sha(path: Path) -> str:
    from phbench.probes import file_sha256

    return file_sha256(path)
