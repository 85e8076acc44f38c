"""Small real runs of `phbench-train` (160 env frames): checkpoint and replay snapshot form one
pair, also when a run is killed between the writes; SIGTERM checkpoints a run where it is; a
resumed run closes the interrupted episodes, keeps the train ratio and ends where an
uninterrupted run ends; the same command trains the same run, and another seed another one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phbench.rundir import records
from tests.helpers import REPO

pytestmark = pytest.mark.slow

# 160 env frames with a checkpoint every 60: saves after ~60 and ~120 frames, then the final
# one. Episodes of 100 frames (50 agent steps), so both checkpoints fall inside an episode.
OVERRIDES = [
    "budget=smoke",
    "torch_threads=1",
    "method=r2dreamer",
    "env.task=walker_walk",
    "budget.env_frames=160",
    "budget.checkpoint_every_frames=60",
    "budget.eval_every_frames=1000",
    "env.time_limit=100",
]

# phbench-train with a replay that SIGKILLs the process right after its Nth snapshot is on
# disk, i.e. between the replay write and the checkpoint write of that save.
KILL_AFTER_SAVE = """
import os, signal, sys
from phbench import build, train
from phbench.data.replay import Replay

KILL_AT = int(sys.argv[1])

class KilledAfterSave(Replay):
    saves = 0

    def save(self, path):
        super().save(path)
        KilledAfterSave.saves += 1
        if KilledAfterSave.saves == KILL_AT:
            os.kill(os.getpid(), signal.SIGKILL)

build.Replay = KilledAfterSave
sys.argv = ["phbench-train", *sys.argv[2:]]
train.main()
"""


# phbench-train that sends itself SIGTERM once, during the collection after the env-frame count
# first reaches argv[1]: between the scheduled checkpoints, inside an update's collection.
TERM_AT_FRAMES = """
import os, signal, sys
from phbench import train
from phbench.loop import OnlineLoop

TERM_AT = int(sys.argv[1])
collect_step = OnlineLoop.collect_step

def collect_then_term(self):
    collect_step(self)
    if self.env_frames >= TERM_AT and not getattr(OnlineLoop, "termed", False):
        OnlineLoop.termed = True
        os.kill(os.getpid(), signal.SIGTERM)

OnlineLoop.collect_step = collect_then_term
sys.argv = ["phbench-train", *sys.argv[2:]]
train.main()
"""


def run(args: list[str], run_dir: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*args, *OVERRIDES, f"hydra.run.dir={run_dir}"],
        cwd=REPO,
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
        capture_output=True,
        text=True,
        timeout=600,
    )


def loop_state(checkpoint: Path) -> dict:
    return records.loop_counters(checkpoint)


def stream0(replay_file: Path, key: str) -> np.ndarray:
    with np.load(replay_file) as data:
        return data[f"0/{key}"][: int(data["total"][0])]


@pytest.fixture(scope="module")
def killed_then_resumed(tmp_path_factory) -> dict:
    """A run killed between the replay and checkpoint writes of its second save, what it left
    on disk, and the same command rerun to completion."""
    run_dir = tmp_path_factory.mktemp("pair") / "run"
    killed = run([sys.executable, "-c", KILL_AFTER_SAVE, "2"], run_dir)
    assert killed.returncode == -9, killed.stderr[-3000:]
    folder = run_dir / "checkpoints"
    left = {
        "files": sorted(p.name for p in folder.iterdir()),
        "state": loop_state(folder / "last.ckpt"),
        "is_last": stream0(folder / "replay-1.npz", "is_last"),
    }
    left["lock_pid"] = json.loads((run_dir / "run.lock").read_text())["pid"]  # SIGKILL left it
    resumed = run([sys.executable, "-m", "phbench.train"], run_dir)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    final = loop_state(folder / "last.ckpt")
    return {"run_dir": run_dir, "left": left, "final": final, "resumed": resumed}


def test_kill_between_the_writes_leaves_the_previous_pair(killed_then_resumed) -> None:
    left = killed_then_resumed["left"]
    # The second replay reached the disk, its checkpoint did not: last.ckpt is the first save's
    # and names the first snapshot, which holds exactly the steps that checkpoint counted.
    assert left["files"] == ["last.ckpt", "replay-1.npz", "replay-2.npz"]
    assert left["state"]["replay_file"] == "replay-1.npz"
    assert len(left["is_last"]) == left["state"]["agent_steps"]


def test_resume_completes_and_keeps_one_snapshot(killed_then_resumed) -> None:
    """The rerun takes over the killed process's lock, loads our checkpoint explicitly (no
    torch.load warning), ends complete with more updates than the checkpoint held, keeps only
    the newest snapshot, and logs no update twice."""
    run_dir, final = killed_then_resumed["run_dir"], killed_then_resumed["final"]
    left, resumed = killed_then_resumed["left"], killed_then_resumed["resumed"]
    assert f"took over the lock of process {left['lock_pid']} on " in resumed.stdout
    assert not (run_dir / "run.lock").exists()  # released at the end
    assert "weights_only" not in resumed.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["env_frames"] == 160
    assert summary["updates"] == final["updates"] > left["state"]["updates"]
    files = sorted(p.name for p in (run_dir / "checkpoints").iterdir())
    assert files == ["last.ckpt", final["replay_file"]]
    assert (
        len(stream0(run_dir / "checkpoints" / final["replay_file"], "is_last"))
        == (final["agent_steps"])
    )
    logged = pd.read_csv(run_dir / "train.csv").dropna(subset=["train/loss/policy"])
    assert logged["env_frames"].is_monotonic_increasing
    segments = json.loads((run_dir / "manifest.json").read_text())["segments"]
    assert len(segments) == 2  # the first start and the resume, each with its device
    assert all(seg["device"].startswith("cpu") for seg in segments)


def test_resume_closes_the_interrupted_episode_as_a_truncation(killed_then_resumed) -> None:
    """The step stored last before the resume becomes `is_last` (not terminal), and the resumed
    run's first stored step starts a new episode."""
    left, run_dir = killed_then_resumed["left"], killed_then_resumed["run_dir"]
    boundary = left["state"]["agent_steps"]  # steps in the resumed-from snapshot (one env)
    assert not left["is_last"][-1]  # the checkpoint fell inside an episode
    replay = run_dir / "checkpoints" / killed_then_resumed["final"]["replay_file"]
    is_last, is_first = stream0(replay, "is_last"), stream0(replay, "is_first")
    terminal, action = stream0(replay, "is_terminal"), stream0(replay, "action")
    assert is_last[boundary - 1] and not terminal[boundary - 1]
    assert not action[boundary - 1].any()  # zero, as after every is_last
    assert is_first[boundary]
    # Only the closing step changed before the boundary: no other episode end was invented.
    np.testing.assert_array_equal(is_last[: boundary - 1], left["is_last"][:-1])


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    """The killed run's command, run once without interruption in a fresh folder."""
    run_dir = tmp_path_factory.mktemp("uninterrupted") / "run"
    proc = run([sys.executable, "-m", "phbench.train"], run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir


def achieved_ratio_gap(state: dict) -> float:
    """Updates short of (or beyond) B*T/train_ratio per agent step since updates began."""
    per_update = 4 * 16 / 16  # smoke: batch 4 x 16 at train ratio 16
    return state["updates"] - (state["agent_steps"] - state["train_start_steps"]) / per_update


def test_resumed_run_matches_the_uninterrupted_one(killed_then_resumed, uninterrupted) -> None:
    """Same frames, and updates and replay steps within one: an auto-reset after an episode's
    last step is an agent step without env frames, and a resume, which cuts the interrupted
    episode short and starts a new one, shifts where those steps fall. The train ratio holds
    within one update in both."""
    resumed = killed_then_resumed["final"]
    reference = loop_state(uninterrupted / "checkpoints" / "last.ckpt")
    assert resumed["env_frames"] == reference["env_frames"] == 160
    assert abs(resumed["updates"] - reference["updates"]) <= 1
    assert abs(resumed["agent_steps"] - reference["agent_steps"]) <= 1
    for state in (resumed, reference):
        assert abs(achieved_ratio_gap(state)) <= 1, state


@pytest.fixture(scope="module")
def termed_then_resumed(tmp_path_factory) -> dict:
    """A run sent SIGTERM at 90 env frames (after the 60-frame checkpoint, before the 120-frame
    one), what it left on disk, and the same command rerun to completion."""
    run_dir = tmp_path_factory.mktemp("term") / "run"
    termed = run([sys.executable, "-c", TERM_AT_FRAMES, "90"], run_dir)
    folder = run_dir / "checkpoints"
    left = {
        "returncode": termed.returncode,
        "stderr": termed.stderr,
        "files": sorted(p.name for p in folder.iterdir()),
        "state": loop_state(folder / "last.ckpt"),
        "complete": (run_dir / "summary.json").exists(),
        "lock": (run_dir / "run.lock").exists(),
    }
    left["steps_in_replay"] = len(stream0(folder / left["state"]["replay_file"], "is_last"))
    resumed = run([sys.executable, "-m", "phbench.train"], run_dir)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    return {"run_dir": run_dir, "left": left, "final": loop_state(folder / "last.ckpt")}


def test_sigterm_checkpoints_the_run_where_it_is_and_exits_143(termed_then_resumed) -> None:
    left = termed_then_resumed["left"]
    assert left["returncode"] == 143, left["stderr"][-3000:]
    frames = left["state"]["env_frames"]
    # Saved at the boundary of the update whose collection got the signal: past 90 frames by at
    # most one update's collection (4 agent steps of 2 frames), not the 60-frame save.
    assert 90 <= frames <= 90 + 8
    assert left["state"]["checkpoint_saves"] == 2
    assert left["files"] == ["last.ckpt", "replay-2.npz"]
    assert left["steps_in_replay"] == left["state"]["agent_steps"]
    assert not left["complete"] and not left["lock"]  # not finished; the lock released
    (line,) = [x for x in left["stderr"].splitlines() if x.startswith("phbench-train:")]
    assert f"stopped by SIGTERM at {frames} env frames" in line and "resume" in line


def test_a_run_resumed_after_sigterm_matches_the_uninterrupted_one(
    termed_then_resumed, uninterrupted
) -> None:
    run_dir, resumed = termed_then_resumed["run_dir"], termed_then_resumed["final"]
    reference = loop_state(uninterrupted / "checkpoints" / "last.ckpt")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "complete" and resumed["env_frames"] == 160
    assert abs(resumed["updates"] - reference["updates"]) <= 1
    assert abs(achieved_ratio_gap(resumed)) <= 1, resumed
    logged = pd.read_csv(run_dir / "train.csv").dropna(subset=["train/loss/policy"])
    assert logged["env_frames"].is_monotonic_increasing  # no update counted twice
    assert not logged["step"].duplicated().any()


def run_again(tmp_path_factory, name: str, *overrides: str) -> Path:
    run_dir = tmp_path_factory.mktemp(name) / "run"
    proc = run([sys.executable, "-m", "phbench.train", *overrides], run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir


def update_rows(run_dir: Path) -> pd.DataFrame:
    train = pd.read_csv(run_dir / "train.csv")
    return train.dropna(subset=["train/loss/policy"]).set_index("step")


def test_the_same_command_trains_the_same_run(uninterrupted, tmp_path_factory) -> None:
    """Whole-run determinism on CPU: the uninterrupted run's command again in a fresh folder
    gives the same eval.csv (every column but wall time). The rerun writes one train.csv row per
    5 updates (`logger.log_every`, a logger setting that changes nothing computed): each row
    holds the means of the first run's rows of those updates (rows also end at checkpoints)."""
    again = run_again(tmp_path_factory, "again", "logger.log_every=5")
    evals = [pd.read_csv(r / "eval.csv").drop(columns="wall_s") for r in (uninterrupted, again)]
    pd.testing.assert_frame_equal(*evals)
    every, grouped = update_rows(uninterrupted), update_rows(again)
    assert len(grouped) < len(every) / 2 and grouped.index[-1] == every.index[-1]
    previous = -1
    for step, row in grouped.iterrows():
        block = every.loc[previous + 1 : step]
        assert 1 <= len(block) <= 5 and row["env_frames"] == block["env_frames"].iloc[-1]
        columns = [c for c in block.columns if c.startswith("train/") and block[c].notna().all()]
        np.testing.assert_allclose(row[columns], block[columns].mean(), rtol=1e-5, atol=1e-7)
        previous = step


def test_another_seed_trains_another_run(uninterrupted, tmp_path_factory) -> None:
    other = run_again(tmp_path_factory, "seed1", "seed=1")
    first, second = (pd.read_csv(r / "eval.csv")["return"] for r in (uninterrupted, other))
    assert first[0] != second[0]  # the frame-0 evaluation: other initial weights and episodes
    losses = [update_rows(r)["train/loss/dyn"].iloc[:5] for r in (uninterrupted, other)]
    assert not np.allclose(*losses)
