"""reproduce/diagnose.py and the measurement of `phbench.diagnostics`, with stand-ins for a
trained policy (on a real checkpoint: tests/smoke/test_train_cli.py): what each mode measures,
writes and prints, and the settings it refuses."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phbench import diagnostics
from phbench.diagnostics import episode_returns
from phbench.probes import LoadedRun
from phbench.rundir import reading, records
from tests.fixtures import runs as fixture
from tests.scripts import load_script

diagnose = load_script("diagnose")
learning_check = load_script("learning_check")


class CountingEnv:
    """Episodes of `length` steps; the reward of a step is its action's value, the first
    observation of an episode has reward 0 and is never last."""

    act_dim = 1

    def __init__(self, length: int) -> None:
        self.length, self.t = length, 0

    def obs(self, reward: float) -> dict[str, np.ndarray]:
        return {
            "reward": np.array([reward]),
            "is_last": np.array([self.t == self.length]),
            "is_first": np.array([self.t == 0]),
            "image": np.zeros((1, 3, 2, 2), np.uint8),
            "qpos": np.zeros((1, 2)),
            "energy": np.zeros((1, 2)),
        }

    def reset(self) -> dict[str, np.ndarray]:
        self.t = 0
        return self.obs(0.0)

    def step(self, action: np.ndarray) -> dict[str, np.ndarray]:
        self.t += 1
        return self.obs(float(action[0, 0]))


class TwoWayAgent:
    """Acts 1.0 with its mean and 3.0 with samples."""

    def act(self, obs, state, explore: bool):
        return np.array([[3.0 if explore else 1.0]]), state


def test_returns_sum_an_episodes_rewards_for_each_way_of_acting() -> None:
    loaded = LoadedRun(agent=TwoWayAgent(), cfg=None, env=CountingEnv(length=4))
    np.testing.assert_array_equal(episode_returns(loaded, 3, explore=False), [4.0] * 3)
    np.testing.assert_array_equal(episode_returns(loaded, 2, explore=True), [12.0] * 2)


ROWS = pd.DataFrame(
    {
        "start": [2, 2, 2],
        "action": [-1.0, 0.0, 1.0],
        "real_return": [1.0, 2.0, 5.0],
        "model_return": [2.0, 2.5, 3.25],
    }
)


@pytest.fixture
def measured(monkeypatch) -> list[tuple[Path, int, int, list[int]]]:
    """`diagnostics.measure` replaced by a stand-in returning ROWS and fixed returns; the list
    gathers (run, episodes, horizon, starts) of each call."""
    calls: list[tuple[Path, int, int, list[int]]] = []

    def measure(run_dir, episodes, horizon, starts):
        calls.append((Path(run_dir), episodes, horizon, list(starts)))
        content = {
            "format": records.DIAGNOSTICS_FORMAT,
            "summary_sha256": reading.summary_sha256(run_dir),
            "checkpoint_frames": 1000,
            "episodes": episodes,
            "policy_mean_returns": [10.0, 20.0, 60.0][:episodes],
            "policy_sample_returns": [5.0, 7.0, 9.0][:episodes],
            "action_effects": {"model_spread": 1.25, "rank_rho": None, "real_spread": 4.0,
                               "spread_ratio": 0.3125},
            "action_effects_setup": {"horizon": horizon, "starts": list(starts)},
        }  # fmt: skip
        return content, ROWS

    monkeypatch.setattr(diagnostics, "measure", measure)  # diagnose() calls it too
    return calls


def with_checkpoint(runs_root: Path, tmp_path: Path, method: str, task: str, seed: int) -> Path:
    """A copy of a fixture run folder with a (stand-in) final checkpoint."""
    run = tmp_path / f"{method}_{task}_seed{seed}"
    shutil.copytree(records.run_folder(runs_root / fixture.EXPERIMENT, method, task, seed), run)
    (run / records.CHECKPOINT_FILE).parent.mkdir()
    (run / records.CHECKPOINT_FILE).write_bytes(b"")
    return run


def test_print_shows_every_episode_and_action_row_and_writes_nothing(
    runs_root, tmp_path, measured, capsys
) -> None:
    run = with_checkpoint(runs_root, tmp_path, "ph_dreamer", "walker_walk", 1)  # incomplete
    scores = tmp_path / "scores"
    argv = ["--print", str(run), "--episodes=3", "--horizon=4", "--starts", "2", "5"]
    diagnose.main([*argv, f"--scores-dir={scores}"])
    assert measured == [(run, 3, 4, [2, 5])]
    out = capsys.readouterr().out
    assert f"{run}: policy mean 30.0, samples 7.0 (3 episodes each)" in out
    assert "spread 0.31, rank rho nan" in out
    assert "policy mean: 30.0 +- 26.5; per episode 10 20 60" in out
    assert "policy samples: 7.0 +- 2.0; per episode 5 7 9" in out
    assert "4-step reward sums" in out
    table = out.split("MuJoCo (real) and model:\n")[1].splitlines()
    assert table[0].split() == ["start", "action", "real_return", "model_return"]
    assert [row.split() for row in table[1:]] == [
        ["2", "-1.00", "1.00", "2.00"],
        ["2", "0.00", "2.00", "2.50"],
        ["2", "1.00", "5.00", "3.25"],
    ]
    assert not (run / records.DIAGNOSTICS_FILE).exists() and not scores.exists()


def test_what_is_written_goes_beside_the_score_once_unless_forced(
    runs_root, tmp_path, measured, capsys
) -> None:
    run = with_checkpoint(runs_root, tmp_path, "r2dreamer", "cheetah_run", 1)
    scores = tmp_path / "scores"
    argv = [str(run), "--episodes=2", f"--scores-dir={scores}", "--experiment=measured"]
    diagnose.main(argv)
    written = reading.read_diagnostics(run)
    assert written["policy_mean_returns"] == [10.0, 20.0] and written["episodes"] == 2
    assert written["action_effects_setup"] == {"horizon": 15, "starts": [10, 30, 50, 70]}
    score = records.run_folder(scores / "measured" / fixture.BUDGET, "r2dreamer", "cheetah_run", 1)
    assert (score / records.DIAGNOSTICS_FILE).read_bytes() == (
        run / records.DIAGNOSTICS_FILE
    ).read_bytes()
    assert f"; scores {score}" in capsys.readouterr().out
    diagnose.main(argv)  # measured already: exported again, not measured again
    assert len(measured) == 1
    diagnose.main([*argv, "--force"])
    assert len(measured) == 2


def test_no_export_leaves_it_in_the_run_folder_where_the_learning_check_reads_it(
    runs_root, tmp_path, measured
) -> None:
    run = with_checkpoint(runs_root, tmp_path, "r2dreamer", "walker_walk", 0)
    diagnose.main([str(run), "--no-export", f"--scores-dir={tmp_path / 'scores'}"])
    assert not (tmp_path / "scores").exists()
    record = reading.read_run(run)
    assert learning_check.action_effect_summary(record) == {
        "model_spread": 1.25, "rank_rho": None, "real_spread": 4.0, "spread_ratio": 0.3125
    }  # fmt: skip
    table = learning_check.summary_table([record], {"random": np.array([1.0, 2.0])})
    assert table.splitlines()[2].endswith("| 1.25 / 4.00, nan |")


def test_all_measures_complete_runs_with_a_checkpoint_and_print_any(
    runs_root, tmp_path, measured, capsys
) -> None:
    complete = with_checkpoint(runs_root, tmp_path, "r2dreamer", "walker_walk", 0)
    incomplete = with_checkpoint(runs_root, tmp_path, "ph_dreamer", "walker_walk", 1)
    shutil.copytree(  # complete, but no checkpoint to measure
        records.run_folder(runs_root / fixture.EXPERIMENT, "dreamerv3", "cheetah_run", 0),
        tmp_path / "unmeasurable",
    )
    diagnose.main(["--all", "--no-export", str(tmp_path)])
    assert [call[0] for call in measured] == [complete]
    diagnose.main(["--all", "--print", str(tmp_path)])
    assert sorted(call[0] for call in measured[1:]) == sorted([complete, incomplete])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--episodes=1"], "--episodes 1: need at least 2 for a spread"),
        (["--horizon=0"], "--horizon 0: need at least 1 agent step"),
        (["--starts", "3", "-1"], "--starts -1: agent steps are 0 or more"),
        ([], "not a complete run folder (no summary.json)"),
        (["--print"], "no checkpoints/last.ckpt to measure"),
        (["--all"], "no complete run with checkpoints/last.ckpt below"),
        (["--all", "--print"], "no run with checkpoints/last.ckpt below"),
    ],
)
def test_what_cannot_be_measured_is_refused_naming_it(
    runs_root, tmp_path, measured, argv, message
) -> None:
    incomplete = records.run_folder(runs_root / fixture.EXPERIMENT, "ph_dreamer", "walker_walk", 1)
    target = runs_root / fixture.EXPERIMENT if "--all" in argv else incomplete
    with pytest.raises(SystemExit, match=rf"^diagnose\.py: .*{re.escape(message)}"):
        diagnose.main([str(target), *argv])
    assert measured == []


def test_print_and_no_export_are_exclusive(capsys) -> None:
    with pytest.raises(SystemExit) as exited:
        diagnose.main(["--print", "--no-export", "run"])
    assert exited.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err
