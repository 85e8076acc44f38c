"""Resuming an OnlineLoop from its checkpoint state: the replay snapshot it names must match it,
and the interrupted episodes are closed as truncations."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from tqdm import tqdm

from phbench.data.replay import Replay
from phbench.envs import VectorEnv
from phbench.loop import REPLAY_FILE, CheckpointError, LoopSettings, OnlineLoop


def step(k: int, num_envs: int = 1, is_last: bool = False) -> dict[str, np.ndarray]:
    return {
        "action": np.full((num_envs, 2), 0.5 + k, np.float32),
        "reward": np.full(num_envs, float(k), np.float32),
        "is_first": np.full(num_envs, k == 0),
        "is_last": np.full(num_envs, is_last),
        "is_terminal": np.zeros(num_envs, bool),
        "deter": np.zeros((num_envs, 1), np.float16),
    }


@pytest.fixture(scope="module")
def env():
    env = VectorEnv("walker_walk", [0], parallel=False)
    yield env
    env.close()


def loop_for(run_dir: Path, env, replay: Replay) -> OnlineLoop:
    settings = LoopSettings(
        budget_frames=100,
        eval_every_frames=50,
        eval_episodes=1,
        checkpoint_every_frames=50,
        batch_size=1,
        batch_length=2,
        train_ratio=1.0,
        action_repeat=2,
        train_start_frames=0,
    )
    info = dict(method="r2dreamer", task="walker_walk", seed=0, budget="smoke", experiment="t")
    return OnlineLoop(env, env, replay, settings, run_dir, info, progress=False)


def saved_replay(folder: Path, name: str, steps: int) -> None:
    replay = Replay(1, 100)
    for k in range(steps):
        replay.add(step(k))
    folder.mkdir(parents=True, exist_ok=True)
    replay.save(folder / name)


def checkpoint_state(agent_steps: int, **extra) -> dict:
    return {"env_frames": 2 * agent_steps, "agent_steps": agent_steps, "updates": 0} | extra


def test_a_checkpoint_without_a_replay_name_reads_replay_npz(tmp_path: Path, env) -> None:
    """Checkpoints written before snapshots were named pair with checkpoints/replay.npz."""
    saved_replay(tmp_path / "checkpoints", REPLAY_FILE, 5)
    loop = loop_for(tmp_path, env, Replay(1, 100))
    loop.load_state_dict(checkpoint_state(5))
    assert loop.replay_file == REPLAY_FILE and int(loop.replay.total[0]) == 5
    assert loop.replay.arrays[0]["is_last"][:5].tolist() == [False] * 4 + [True]  # closed


def test_a_replay_from_another_save_is_refused(tmp_path: Path, env) -> None:
    saved_replay(tmp_path / "checkpoints", "replay-2.npz", 5)
    loop = loop_for(tmp_path, env, Replay(1, 100))
    with pytest.raises(CheckpointError, match="holds 5 steps but the checkpoint counted 4"):
        loop.load_state_dict(checkpoint_state(4, replay_file="replay-2.npz"))


def test_a_missing_replay_is_refused_naming_it(tmp_path: Path, env) -> None:
    loop = loop_for(tmp_path, env, Replay(1, 100))
    with pytest.raises(CheckpointError, match="replay-3.npz"):
        loop.load_state_dict(checkpoint_state(4, replay_file="replay-3.npz"))


def test_close_open_episodes_marks_a_truncation_only_where_an_episode_is_open() -> None:
    replay = Replay(num_envs=2, capacity=8)  # 4 steps per stream: the last slot has wrapped
    for k in range(6):
        replay.add(step(k, 2) | {"is_last": np.array([False, k == 5])})
    before = {key: [a[key].copy() for a in replay.arrays] for key in ("action", "is_last")}
    replay.close_open_episodes()
    open_stream, ended_stream = replay.arrays
    slot = (6 - 1) % 4
    assert open_stream["is_last"][slot] and not open_stream["is_terminal"][slot]
    assert not open_stream["action"][slot].any()
    others = np.arange(4) != slot
    np.testing.assert_array_equal(open_stream["is_last"][others], before["is_last"][0][others])
    np.testing.assert_array_equal(open_stream["action"][others], before["action"][0][others])
    # The stream whose last step already ends an episode is left as it was.
    np.testing.assert_array_equal(ended_stream["is_last"], before["is_last"][1])
    np.testing.assert_array_equal(ended_stream["action"], before["action"][1])


def test_an_exception_closes_the_progress_bar_first(tmp_path: Path, env) -> None:
    """So the one line a stopped or failed run prints is not appended to the bar's line."""
    loop = loop_for(tmp_path / "run", env, Replay(1, 100))
    console = io.StringIO()
    loop._bar = bar = tqdm(total=100, file=console)
    bar.update(10)
    loop.on_exception(None, None, RuntimeError("update failed"))
    assert loop._bar is None and bar.disable  # tqdm's mark of a closed bar
    assert console.getvalue().endswith("\n")
