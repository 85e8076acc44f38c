"""reproduce/learning_check.py on the fixture runs: curves, final rows, the energy probe and the
action effects of diagnostics.json."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from phbench import diagnostics
from phbench.metrics.alignment import alignment_metrics
from phbench.rundir import reading, records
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


def test_summary_table_shows_the_action_effects_of_this_runs_diagnostics(
    runs: dict, tmp_path: Path
) -> None:
    run = runs["r2dreamer", "walker_walk", "seed0"]
    copy = tmp_path / "seed0"
    shutil.copytree(run.path, copy)
    effects = {"model_spread": 1.0, "rank_rho": 0.5, "real_spread": 4.0, "spread_ratio": 0.25}
    measured = {
        "format": records.DIAGNOSTICS_FORMAT,
        "summary_sha256": reading.summary_sha256(copy),
        "action_effects": effects,
    }
    diagnostics.write(copy, measured)
    baselines = {"random": np.array([1.0, 2.0])}

    def effect_cell(folder: Path) -> str:
        row = learning_check.summary_table([reading.read_run(folder)], baselines).splitlines()[2]
        return row.rsplit("|", 2)[-2].strip()

    assert effect_cell(copy) == "1.00 / 4.00, 0.50"
    diagnostics.write(copy, measured | {"action_effects": effects | {"rank_rho": None}})
    assert effect_cell(copy) == "1.00 / 4.00, nan"  # undefined (a constant series): null
    assert effect_cell(run.path) == "-"  # never measured
    # Trained again since it was measured: the diagnostics are of another run.
    summary = json.loads((copy / records.SUMMARY_FILE).read_text())
    (copy / records.SUMMARY_FILE).write_text(json.dumps(summary | {"wall_s": 1.0}))
    assert effect_cell(copy) == "-"
