"""Kept checkpoint pairs and forks, on small real PH-Dreamer runs (160 env frames, stage 2 from
frame 128): a kept pair survives the rolling save and a kill between its two writes; a run stops
at `stop_after_frames` resumably; a fork starts from exactly the parent's pair, the same fork
command trains the same fork, another fork seed another one, and a key that could change the
state before the fork is refused without anything written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from phbench import fork as forks
from phbench.fork import pair_digest
from phbench.loop import KEPT_CHECKPOINT, KEPT_REPLAY, kept_pair_dir
from phbench.rundir import records
from tests.helpers import REPO

pytestmark = pytest.mark.slow

STAGE2 = 128  # 0.8 x 160
OVERRIDES = [
    "budget=smoke",
    "torch_threads=1",
    "method=ph_dreamer",
    "env.task=walker_walk",
    "budget.env_frames=160",
    "budget.checkpoint_every_frames=60",
    "budget.eval_every_frames=1000",
    "env.time_limit=100",
    "method.constraints.calibration_updates=2",
]

# phbench-train whose replay SIGKILLs the process right after the kept pair's replay is written
# (the save into a kept pair's temporary folder), before its checkpoint.
KILL_IN_KEPT_SAVE = """
import os, signal, sys
from phbench import build, train
from phbench.data.replay import Replay

class KilledInKeep(Replay):
    def save(self, path):
        super().save(path)
        if ".tmp" in str(path.parent.name):
            os.kill(os.getpid(), signal.SIGKILL)

build.Replay = KilledInKeep
sys.argv = ["phbench-train", *sys.argv[1:]]
train.main()
"""


def run(args: list[str], *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*args, *extra],
        cwd=REPO,
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
        capture_output=True,
        text=True,
        timeout=600,
    )


def train(*extra: str) -> subprocess.CompletedProcess:
    return run([sys.executable, "-m", "phbench.train"], *extra)


@pytest.fixture(scope="module")
def parent(tmp_path_factory) -> Path:
    """A parent killed inside its kept save, then rerun with stop_after_frames at stage 2."""
    run_dir = tmp_path_factory.mktemp("parent") / "run"
    killed = run([sys.executable, "-c", KILL_IN_KEPT_SAVE], *OVERRIDES, f"hydra.run.dir={run_dir}")
    assert killed.returncode == -9, killed.stderr[-3000:]
    kept_root = run_dir / "checkpoints" / "kept"
    assert not kept_pair_dir(run_dir, STAGE2).exists()  # the kill left no half pair
    left = [p.name for p in kept_root.iterdir()]
    assert left and all(n.startswith(f".frames-{STAGE2}.") and n.endswith(".tmp") for n in left)
    stopped = train(*OVERRIDES, f"stop_after_frames={STAGE2}", f"hydra.run.dir={run_dir}")
    assert stopped.returncode == 0, stopped.stderr[-3000:]
    assert "stop_after_frames" in stopped.stdout
    return run_dir


def test_the_kept_pair_is_whole_and_outlives_the_rolling_save(parent, tmp_path) -> None:
    kept = kept_pair_dir(parent, STAGE2)
    assert sorted(p.name for p in kept.iterdir()) == [KEPT_REPLAY, KEPT_CHECKPOINT]
    assert [p.name for p in (parent / "checkpoints" / "kept").iterdir()] == [kept.name]  # tmp gone
    state = records.loop_counters(kept / KEPT_CHECKPOINT)
    assert state["replay_file"] == KEPT_REPLAY
    with np.load(kept / KEPT_REPLAY) as data:
        assert int(data["total"].sum()) == state["agent_steps"]
    assert STAGE2 <= state["env_frames"] <= STAGE2 + 8  # the first boundary at or past N
    assert not (parent / records.SUMMARY_FILE).exists()  # stopped, not complete
    # Before stage 2's first update: no dual step taken, the agent's clock before N.
    ckpt = torch.load(kept / KEPT_CHECKPOINT, map_location="cpu", weights_only=False)
    assert int(ckpt["state_dict"]["dual.updates"]) == 0
    assert int(ckpt["state_dict"]["env_frames"]) < STAGE2
    # The rolling saves of the rest of the run (a copy, finished) leave the pair as it was.
    copy = tmp_path / "run"
    subprocess.run(["cp", "-r", str(parent), str(copy)], check=True)
    before = (kept_pair_dir(copy, STAGE2) / KEPT_REPLAY).read_bytes()
    finished = train(*OVERRIDES, f"hydra.run.dir={copy}")
    assert finished.returncode == 0, finished.stderr[-3000:]
    assert records.is_complete(copy)
    assert (kept_pair_dir(copy, STAGE2) / KEPT_REPLAY).read_bytes() == before


def test_a_stopped_run_rerun_with_the_same_limit_does_nothing(parent) -> None:
    again = train(*OVERRIDES, f"stop_after_frames={STAGE2}", f"hydra.run.dir={parent}")
    assert again.returncode == 0 and "nothing to do" in again.stdout


def fork(parent: Path, run_dir: Path, seed: int, *extra: str) -> subprocess.CompletedProcess:
    return train(
        f"fork.parent={parent}",
        f"fork.frames={STAGE2}",
        f"fork.seed={seed}",
        "fork.arm=frozen",
        "method.constraints.dual_lr=0",
        *extra,
        f"hydra.run.dir={run_dir}",
    )


def test_a_fork_starts_from_the_parents_pair(parent, tmp_path) -> None:
    run_dir = tmp_path / "fork"
    proc = fork(parent, run_dir, 0, f"stop_after_frames={STAGE2}")  # stops before its first update
    assert proc.returncode == 0, proc.stderr[-3000:]
    kept = kept_pair_dir(parent, STAGE2)
    theirs = torch.load(kept / KEPT_CHECKPOINT, map_location="cpu", weights_only=False)
    ours = torch.load(run_dir / records.CHECKPOINT_FILE, map_location="cpu", weights_only=False)
    assert theirs["state_dict"].keys() == ours["state_dict"].keys()
    for key, value in theirs["state_dict"].items():
        assert torch.equal(value, ours["state_dict"][key]), key
    for a, b in zip(
        theirs["optimizer_states"][0]["state"].values(),
        ours["optimizer_states"][0]["state"].values(),
        strict=True,
    ):
        for name in a:
            assert torch.equal(torch.as_tensor(a[name]), torch.as_tensor(b[name])), name
    replay = (
        run_dir
        / "checkpoints"
        / records.loop_counters(run_dir / records.CHECKPOINT_FILE)["replay_file"]
    )
    with np.load(kept / KEPT_REPLAY) as p, np.load(replay) as f:
        np.testing.assert_array_equal(p["total"], f["total"])
        for key in p.files:
            if "/" not in key:  # total (compared above), rng (reseeded)
                continue
            # The open episode's last step is closed as a truncation (is_last, action zeroed).
            stored = int(p["total"][int(key.split("/")[0])])
            n = stored - 1 if key.endswith(("is_last", "/action")) else stored
            np.testing.assert_array_equal(p[key][:n], f[key][:n], err_msg=key)
    config = json.loads((run_dir / records.MANIFEST_FILE).read_text())["config"]
    parent_manifest = json.loads((parent / records.MANIFEST_FILE).read_text())
    assert config["fork"]["parent_config_sha256"] == parent_manifest["config_sha256"]
    assert config["fork"]["frames"] == STAGE2 and config["fork"]["seed"] == 0
    assert config["fork"]["pair_sha256"] == pair_digest(kept / KEPT_CHECKPOINT)


@pytest.fixture(scope="module")
def forked(parent, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("forks")
    runs = {
        "a": (0, "experiment_name=a"),
        "b": (0, "experiment_name=b"),
        "other": (1, "experiment_name=a"),
    }
    out = {}
    for name, (seed, extra) in runs.items():
        proc = fork(parent, root / name, seed, extra)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[name] = root / name
    return out


def update_rows(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / "train.csv").dropna(subset=["train/loss/policy"]).set_index("step")


def test_the_same_fork_command_trains_the_same_fork(forked) -> None:
    a, b = forked["a"], forked["b"]
    evals = [pd.read_csv(r / "eval.csv").drop(columns="wall_s") for r in (a, b)]
    pd.testing.assert_frame_equal(*evals)
    rows = [update_rows(r) for r in (a, b)]
    columns = [
        c for c in rows[0].columns if c.startswith("train/") and "wall" not in c and "fps" not in c
    ]
    pd.testing.assert_frame_equal(rows[0][columns], rows[1][columns])
    summary = json.loads((a / records.SUMMARY_FILE).read_text())
    assert summary["fork"]["arm"] == "frozen" and summary["env_frames"] == 160


def test_another_fork_seed_trains_another_fork(forked) -> None:
    rows = [update_rows(forked[k])["train/loss/policy"] for k in ("a", "other")]
    assert not np.allclose(rows[0].iloc[:5], rows[1].iloc[:5])


def test_a_fork_may_not_change_the_state_before_it(parent, tmp_path) -> None:
    run_dir = tmp_path / "refused"
    proc = fork(parent, run_dir, 0, "model.units=64")
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert "model.units cannot be overridden in a fork" in line
    assert not run_dir.exists()
    missing = fork(parent, run_dir, 0, "fork.frames=999")
    assert missing.returncode == 2 and "kept no checkpoint pair" in missing.stderr


def test_forks_have_their_own_identity() -> None:
    a = forks.default_arm([("method.constraints.dual_lr", "0")])
    b = forks.default_arm([("method.constraints.dual_lr", "0"), ("torch_threads", "2")])
    assert a == b  # runtime keys do not name an arm
    assert a != forks.default_arm([("method.constraints.dual_lr", "0.1")])
    seeds = {forks.stream_seed(p, 16000, k) for p in range(4) for k in range(2)}
    assert len(seeds) == 8
