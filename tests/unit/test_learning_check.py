"""reproduce/learning_check.py on the fixture runs: curves, final rows and the energy probe."""

from pathlib import Path

import numpy as np
import pytest

from phbench.metrics.alignment import alignment_metrics
from phbench.rundir import reading
from tests.fixtures import runs as fixture
from tests.scripts import load_script

REPO = Path(__file__).resolve().parents[2]


learning_check = load_script("learning_check")  # it imports its sibling trivial_policies


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = fixture.make_runs(tmp_path_factory.mktemp("runs"))
    found = reading.find_runs(root / fixture.EXPERIMENT)
    return {(p.parts[-3], p.parts[-2], p.name): reading.read_run(p) for p in found}


def test_eval_curve_averages_the_episodes_of_each_evaluation(runs: dict) -> None:
    curve = learning_check.eval_curve(runs["r2dreamer", "cheetah_run", "seed1"])
    assert list(curve.env_frames) == list(fixture.EVAL_FRAMES)
    final = fixture.final_return("r2dreamer", "cheetah_run", 1)
    levels = [final * f / fixture.BUDGET_FRAMES for f in fixture.EVAL_FRAMES]
    np.testing.assert_allclose(curve.return_mean, levels)
    # The two episodes are level -+ 5: sample std sqrt(50).
    np.testing.assert_allclose(curve.return_std, np.sqrt(50.0))
    assert (curve.episodes == fixture.EPISODES).all()


def test_energy_alignment_only_for_runs_with_an_energy_probe(runs: dict) -> None:
    ph = runs["ph_dreamer", "cheetah_run", "seed0"]
    with np.load(ph.probes) as probes:
        expected = alignment_metrics(probes)
    assert learning_check.energy_alignment(ph) == expected
    assert 0.9 < expected["r_current"] <= 1.0
    assert learning_check.energy_alignment(runs["r2dreamer", "cheetah_run", "seed0"]) == {}


def test_summary_table_lists_final_returns_beside_the_baseline_policies(runs: dict) -> None:
    chosen = [runs["r2dreamer", "walker_walk", "seed0"], runs["ph_dreamer", "walker_walk", "seed1"]]
    baselines = {"random": np.array([10.0, 20.0, 30.0]), "zero": np.array([5.0, 7.0])}
    table = learning_check.summary_table(chosen, baselines)
    lines = table.splitlines()
    final = fixture.final_return("r2dreamer", "walker_walk", 0)
    assert lines[2].startswith("| r2dreamer | complete | 1000 |")
    assert f"{final:.1f} +- {np.sqrt(50.0):.1f} (2 eps)" in lines[2]
    assert "incomplete" in lines[3]  # the fixture's ph_dreamer walker_walk seed1 has no summary
    assert lines[-2].startswith("| random policy |") and "20.0 +- 10.0 (3 eps)" in lines[-2]
    assert lines[-1].startswith("| zero policy |") and "6.0 +- 1.4 (2 eps)" in lines[-1]


def test_summary_table_shows_action_effects_where_measured(runs: dict, tmp_path: Path) -> None:
    import shutil

    import pandas as pd

    run = runs["r2dreamer", "walker_walk", "seed0"]
    copy = tmp_path / "seed0"
    shutil.copytree(run.path, copy)
    pd.DataFrame(
        {
            "start": [0, 0, 0],
            "action": [-1.0, 0.0, 1.0],
            "real_return": [1.0, 2.0, 5.0],
            "model_return": [2.0, 2.5, 3.0],
        }
    ).to_csv(copy / "action_effects.csv", index=False)
    baselines = {"random": np.array([1.0, 2.0])}
    measured = learning_check.summary_table([reading.read_run(copy)], baselines)
    assert measured.splitlines()[2].endswith("| 1.00 / 4.00, 1.00 |")
    plain = learning_check.summary_table([run], baselines)
    assert plain.splitlines()[2].endswith("| - |")
