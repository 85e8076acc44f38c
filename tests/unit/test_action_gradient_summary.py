"""The action-gradient check's summary (`metrics.action_gradient.summarize`) and its table across
parents (`report.paired_report.gradient_table`), against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from phbench.metrics import action_gradient
from phbench.metrics.stats import t_interval
from phbench.report import paired_report


def _rows(states: dict[tuple[int, int], tuple[list[float], list[float]]]) -> pd.DataFrame:
    """One row per (episode, step, dim): MuJoCo's gradient and the model's; action_l2 and random
    are copies of MuJoCo's (cosine 1)."""
    rows = []
    for (episode, step), (mujoco, model) in states.items():
        for dim, (m, g) in enumerate(zip(mujoco, model, strict=True)):
            rows.append(
                {"episode": episode, "step": step, "dim": dim, "mujoco": m, "model": g}
                | {"action_l2": m, "random": m}
            )
    return pd.DataFrame(rows)


# cosines by hand: (1,0)·(1,0) = 1; (1,0)·(0,1) = 0; (1,1)·(1,0) = 1/sqrt 2; (0,1)·(0,-1) = -1
STATES = {
    (0, 10): ([1.0, 0.0], [1.0, 0.0]),
    (0, 20): ([1.0, 0.0], [0.0, 1.0]),
    (0, 30): ([1.0, 1.0], [1.0, 0.0]),
    (1, 10): ([0.0, 1.0], [0.0, -1.0]),
    (2, 10): ([1.0, 0.0], [2.0, 0.0]),
    (2, 20): ([0.0, 0.0], [1.0, 0.0]),  # MuJoCo's gradient is 0: no cosine
}


def test_the_cosine_is_averaged_per_episode_and_its_interval_is_over_episodes() -> None:
    summary = action_gradient.summarize(_rows(STATES)).set_index("predictor")
    per_episode = [(1 + 0 + 2**-0.5) / 3, -1.0, 1.0]
    model = summary.loc["model"]
    assert model["states"] == 5 and model["episodes"] == 3
    assert model["cosine"] == pytest.approx(np.mean(per_episode))
    low, high = t_interval(per_episode)
    assert (model["cosine_low"], model["cosine_high"]) == pytest.approx((low, high))
    # (state, dim) pairs where MuJoCo moved, MuJoCo's sign against the model's:
    # (+,+) (+,0) (+,+) (+,0) (+,-) (+,+): 3 of 6 agree
    assert model["sign_agreement"] == pytest.approx(3 / 6)
    assert summary.loc["action_l2", "cosine"] == pytest.approx(1.0)


def test_two_parents_add_a_row_per_predictor_over_parents(tmp_path) -> None:
    folder = tmp_path / "action_gradient"
    folder.mkdir()
    _rows(STATES).to_csv(folder / "seed0.csv", index=False)
    other = {key: (mujoco, mujoco) for key, (mujoco, _) in STATES.items()}  # model exact
    _rows(other).to_csv(folder / "seed1.csv", index=False)
    table = paired_report.gradient_table(folder)
    assert list(table["parent_seed"]) == ["0"] * 3 + ["1"] * 3 + ["all"] * 3
    model = table[table["predictor"] == "model"].set_index("parent_seed")
    assert model.loc["1", "cosine"] == pytest.approx(1.0)
    assert model.loc["all", "cosine"] == pytest.approx((model.loc["0", "cosine"] + 1.0) / 2)
    low, high = t_interval([model.loc["0", "cosine"], 1.0])
    assert (model.loc["all", "cosine_low"], model.loc["all", "cosine_high"]) == pytest.approx(
        (low, high)
    )
    assert model.loc["all", "states"] == 10
    text = paired_report.gradient_markdown(table)
    assert "| all | model | 10 |" in text and "interval over the episodes" in text
