"""Two training and two evaluation envs in a real short run (tests.online): the train ratio
holds over all envs' agent steps, every stream feeds the batches, and each evaluation episode is
counted once."""

from __future__ import annotations

import pandas as pd
import pytest

from tests.online import recorded_run

B, T, RATIO = 2, 8, 8  # tests.online.SMALL_RUN


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    run_dir = tmp_path_factory.mktemp("several")
    overrides = ("train.env_num=2", "train.eval_env_num=2", "budget.eval_episodes=3")
    return recorded_run(run_dir, *overrides) | {"run_dir": run_dir}


def test_train_ratio_counts_the_agent_steps_of_every_env(run) -> None:
    """updates x B x T = train_ratio x agent steps since updates began, within one update."""
    loop = run["loop"]
    collected = loop.agent_steps - loop.train_start_steps
    assert loop.agent_steps == 2 * int(run["replay"].total[0])  # lock-step: both streams
    assert abs(loop.updates - collected * RATIO / (B * T)) <= 1
    assert loop.updates > 5


def test_batches_come_from_both_streams(run) -> None:
    streams = {int(i) for u in run["recorder"].updates for i in u["batch"].env_index}
    assert streams == {0, 1}


def test_each_evaluation_episode_is_counted_once(run) -> None:
    """3 episodes on 2 envs: two rounds, the second round's extra episode is not recorded."""
    evals = pd.read_csv(run["run_dir"] / "eval.csv")
    assert evals["env_frames"].tolist() == [0] * 3 + [160] * 3
    assert evals["episode"].tolist() == [0, 1, 2] * 2
    assert (evals["length"] == 20).all()  # 40 frames at action repeat 2
    # Episodes 0 and 1 ran side by side on the two eval envs (different seeds), episode 2 on env
    # 0 again after a reset: their returns differ.
    for _, rows in evals.groupby("env_frames"):
        assert rows["return"].nunique() == 3
