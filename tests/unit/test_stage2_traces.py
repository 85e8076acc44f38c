"""reproduce/stage2_traces.py on a constructed train.csv: landmarks, windows, episode returns."""

import numpy as np
import pandas as pd
import pytest

from tests.scripts import load_script

stage2_traces = load_script("stage2_traces")
C = stage2_traces.C


def constructed() -> pd.DataFrame:
    """20 stage-1 updates, 10 calibrating, 41 constrained (lambda_e = its update index);
    an episode return row after every 10th update."""
    n1, n_cal, n_con = 20, 10, 41
    stage = [1.0] * n1 + [2.0] * (n_cal + n_con)
    calibrating = [0.0] * n1 + [1.0] * n_cal + [0.0] * n_con
    updates = pd.DataFrame(
        {
            "env_frames": np.arange(len(stage)) * 4.0,
            "train/ph/stage": stage,
            C + "calibrating": calibrating,
            C + "lambda_energy": [np.nan] * n1 + [0.0] * n_cal + list(range(n_con)),
        }
    )
    episodes = pd.DataFrame(
        {"env_frames": np.arange(10, len(stage), 10) * 4.0 + 1, "train/episode_return": 1.0}
    )
    episodes["train/episode_return"] = np.arange(len(episodes)) * 100.0
    return pd.concat([updates, episodes]).sort_values("env_frames", kind="stable")


def test_landmarks_and_window_means() -> None:
    table = stage2_traces.traces(constructed(), window=3)
    assert list(table.index) == [
        "before stage 2",
        "end of calibration",
        "constrained 1/4",
        "constrained 2/4",
        "constrained 3/4",
        "constrained 4/4",
    ]
    assert table.loc["before stage 2", "env_frames"] == 19 * 4
    assert table.loc["end of calibration", "env_frames"] == 30 * 4
    assert table.loc["constrained 4/4", "env_frames"] == 70 * 4
    # the last three constrained updates hold lambda_e = 38, 39, 40
    assert table.loc["constrained 4/4", "lambda_e"] == pytest.approx(39.0)
    assert table.loc["constrained 2/4", "lambda_e"] == pytest.approx(19.0)
    # returns: the last episode finished by the landmark (rows at frames 41, 81, ... )
    assert table.loc["before stage 2", "episode_return"] == 0.0  # only the frame-41 episode
    assert table.loc["constrained 4/4", "episode_return"] == 500.0  # frame 281 is after 280


def test_run_without_stage_two_is_named() -> None:
    train = constructed()
    with pytest.raises(ValueError, match="no stage-2 updates"):
        stage2_traces.traces(train[train["train/ph/stage"] != 2])


def test_a_run_without_a_stage_column_is_read_over_the_same_frames() -> None:
    """R2-Dreamer: landmarks at the last update before the given frame, then its quarters."""
    train = constructed().drop(columns=["train/ph/stage", C + "calibrating", C + "lambda_energy"])
    train.loc[train["train/episode_return"].isna(), "train/ac/action_std"] = np.arange(71) / 10
    table = stage2_traces.traces(train, window=1, stage2_frames=80.0)  # update 20 is at frame 80
    assert list(table.index) == ["before 80 frames", *(f"after {q}/4" for q in (1, 2, 3, 4))]
    assert list(table["env_frames"]) == [76, 128, 180, 228, 280]  # updates 19, 32, 45, 57, 70
    assert table.loc["before 80 frames", "action_std"] == pytest.approx(1.9)
    assert table.loc["after 4/4", "action_std"] == pytest.approx(7.0)
    with pytest.raises(ValueError, match="no stage column"):
        stage2_traces.traces(train)
