"""The second-task pilot: the multiple of random per task and which task is chosen."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pandas as pd
import pytest

from phbench.report import pilot, trivial_policies
from phbench.report.selection import ScoreRecord, Selection
from tests.fixtures import runs as fixture
from tests.scripts import load_script

REPO = Path(__file__).resolve().parents[2]
TASKS = ("cheetah_run", "walker_walk", "reacher_easy")


def _record(task: str, returns_by_frames: dict[int, list[float]], seed: int = 0) -> ScoreRecord:
    rows = [
        {
            "method": "r2dreamer",
            "task": task,
            "seed": seed,
            "env_frames": f,
            "episode": i,
            "return": r,
        }
        for f, returns in returns_by_frames.items()
        for i, r in enumerate(returns)
    ]
    score = {"method": "r2dreamer", "task": task, "seed": seed}
    return ScoreRecord(Path(task), score, pd.DataFrame(rows))


def _baselines(random: dict[str, list[float]]) -> pd.DataFrame:
    rows = [
        (task, policy, i, value * (0.5 if policy == "zero" else 1.0))
        for task, values in random.items()
        for policy in ("random", "zero")
        for i, value in enumerate(values)
    ]
    return pd.DataFrame(rows, columns=list(trivial_policies.COLUMNS))


def _selection(*records: ScoreRecord) -> Selection:
    return Selection("cpu_pilot", "cpu", list(records), Path("."))


def test_the_largest_multiple_of_random_is_chosen_from_the_final_evaluation() -> None:
    chosen = _selection(
        # the final evaluation (20k frames) counts, not the best or the earlier ones
        _record("cheetah_run", {0: [1.0, 3.0], 16_000: [900.0, 900.0], 20_000: [20.0, 30.0]}),
        _record("walker_walk", {0: [40.0], 20_000: [100.0, 120.0]}),
        _record("reacher_easy", {20_000: [150.0, 170.0, 160.0]}),
    )
    base = _baselines(
        {"cheetah_run": [4.0, 6.0], "walker_walk": [40.0, 50.0], "reacher_easy": [60.0]}
    )
    table = pilot.pilot_table(chosen, base, TASKS)
    assert list(table["task"]) == list(TASKS)
    assert table["final_return"].tolist() == [25.0, 110.0, 160.0]
    assert table["episodes"].tolist() == [2, 2, 3]
    assert table["final_std"].iloc[2] == pytest.approx(10.0)
    assert table["random_return"].tolist() == [5.0, 45.0, 60.0]
    assert table["zero_return"].tolist() == [2.5, 22.5, 30.0]
    assert table["multiple"].tolist() == pytest.approx([5.0, 110.0 / 45.0, 160.0 / 60.0])
    assert table["chosen"].tolist() == [True, False, False]
    assert pilot.choice(table) == "cheetah_run"
    assert pilot.decision(table) == "second task: cheetah_run (final return 5.00x random's)"
    assert "| cheetah_run | 25.0 ± 7.1 | 2 | 5.0 | 2.5 | 5.00 (chosen) |" in pilot.markdown(table)


def test_no_task_is_chosen_below_twice_random_and_the_decision_says_the_best() -> None:
    chosen = _selection(
        _record("cheetah_run", {20_000: [9.0, 11.0]}),  # 2x random would be 10.0 -> 1.0x
        _record("walker_walk", {20_000: [89.0, 89.0]}),  # just below 2x of 45
    )
    base = _baselines({"cheetah_run": [10.0], "walker_walk": [45.0]})
    table = pilot.pilot_table(chosen, base, TASKS)
    assert pilot.choice(table) is None and not table["chosen"].any()
    assert pilot.decision(table) == (
        "second task: none, the largest multiple is 1.98x random's (walker_walk), below 2x "
        "(no multiple for reacher_easy)"
    )
    exactly_twice = _selection(_record("walker_walk", {20_000: [90.0]}))
    assert pilot.choice(pilot.pilot_table(exactly_twice, base, TASKS)) == "walker_walk"


def test_a_task_whose_random_policy_scores_zero_or_nothing_has_no_multiple() -> None:
    chosen = _selection(
        _record("cheetah_run", {20_000: [500.0]}),  # random mean 0: no multiple, never chosen
        _record("walker_walk", {20_000: [100.0]}),  # random mean 40: 2.5x
        _record("reacher_easy", {20_000: [900.0]}),  # no baseline file for it
    )
    base = _baselines({"cheetah_run": [-1.0, 1.0], "walker_walk": [40.0]})
    table = pilot.pilot_table(chosen, base, TASKS)
    assert math.isnan(table["multiple"].iloc[0]) and math.isnan(table["multiple"].iloc[2])
    assert math.isnan(table["random_return"].iloc[2])
    assert pilot.choice(table) == "walker_walk"
    nothing = pilot.pilot_table(_selection(), base, TASKS)
    assert nothing["final_return"].isna().all() and pilot.choice(nothing) is None
    assert pilot.decision(nothing).startswith("second task: none yet")
    assert "| reacher_easy | -- |" in pilot.markdown(nothing)


def test_pilot_script_writes_the_pilot_table_beside_the_pilots_artefacts(tmp_path, capsys) -> None:
    runs = tmp_path / "runs"
    for task in ("cheetah_run", "walker_walk"):  # reacher_easy not trained yet
        fixture._write_run(runs, "r2dreamer", task, 0, "cpu", complete=True)
    shutil.move(runs / fixture.EXPERIMENT, runs / "cpu_pilot")
    base_dir = tmp_path / "trivial_policies"
    trivial_policies.write_returns(base_dir, "cheetah_run", {"random": [10.0, 30.0], "zero": [5.0]})
    trivial_policies.write_returns(
        base_dir, "walker_walk", {"random": [100.0, 200.0], "zero": [50.0]}
    )
    roots = {name: tmp_path / name for name in ("scores", "tables", "figures")}
    argv = ["--no-run", "--runs-root", str(runs), "--policies-dir", str(base_dir)]
    for name, root in roots.items():
        argv += [f"--{name}-dir", str(root)]
    path = load_script("pilot").main(argv)
    assert path == roots["tables"] / "cpu_pilot" / "cpu" / "pilot.csv"
    table = pd.read_csv(path)
    # fixture final returns: R2-Dreamer 400 + task level (cheetah 0, walker_walk 200)
    assert table["final_return"].tolist()[:2] == [400.0, 600.0]
    assert table["multiple"].tolist()[:2] == [20.0, 4.0]
    assert table["chosen"].tolist() == [True, False, False]
    out = capsys.readouterr().out
    assert "second task: cheetah_run (final return 20.00x random's)" in out
    assert "python reproduce/trivial_policies.py reacher_easy --write" in out
    assert (roots["tables"] / "cpu_pilot" / "cpu" / "table1_returns.csv").exists()
    assert (roots["figures"] / "cpu_pilot" / "cpu" / "learning_curves.png").exists()
