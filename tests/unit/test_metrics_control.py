"""Table 3: final-evaluation TEC/MSJ, per-task normalisation by R2-Dreamer, relative change."""

import numpy as np
import pandas as pd
import pytest

from phbench.metrics import control


def test_final_energy_uses_last_evaluation_and_both_terms() -> None:
    rows = pd.DataFrame(
        {
            "method": "m",
            "task": "t",
            "seed": 0,
            "env_frames": [0, 10, 10],
            "tec_work": [100.0, 1.0, 3.0],
            "tec_heat": [100.0, 2.0, 2.0],
            "msj": [9.0, 4.0, 6.0],
        }
    )
    out = control.final_energy(rows).iloc[0]
    assert out["tec"] == 4.0 and out["msj"] == 5.0
    assert control.final_energy(rows, alpha=2.0, beta=0.0).iloc[0]["tec"] == 4.0


def _per_task(values: dict) -> pd.DataFrame:
    return pd.DataFrame([{"method": m, "task": t, "tec": v} for (m, t), v in values.items()])


def test_normalised_by_reference_per_task_then_averaged() -> None:
    per_task = _per_task(
        {
            ("r2dreamer", "a"): 10.0,
            ("r2dreamer", "b"): 200.0,
            ("ph_dreamer", "a"): 9.0,
            ("ph_dreamer", "b"): 170.0,  # 90 and 85
            ("hrssm", "a"): 12.0,
        }
    )
    out = control.normalised_scores(per_task, ["a", "b"], "tec").set_index("method")
    assert out.loc["r2dreamer", "aggregate"] == 100.0
    assert out.loc["ph_dreamer", "aggregate"] == pytest.approx(87.5)
    assert out.loc["ph_dreamer", "change_pct"] == pytest.approx(-12.5)
    assert np.isnan(out.loc["hrssm", "aggregate"]) and out.loc["hrssm", "missing"] == "b"


def test_missing_reference_makes_every_aggregate_missing() -> None:
    per_task = _per_task({("ph_dreamer", "a"): 9.0, ("r2dreamer", "b"): 1.0})
    out = control.normalised_scores(per_task, ["a"], "tec").set_index("method")
    assert np.isnan(out.loc["ph_dreamer", "aggregate"])
    assert not out["reference_present"].any() and out.loc["ph_dreamer", "missing"] == "a"


def test_paper_change_reproduces_headline() -> None:
    assert round(control.paper_change(112.58, 122.10), 2) == -7.80
    assert round(control.paper_change(39.92, 44.05), 2) == -9.38


def test_no_measurements_give_an_empty_table_with_columns() -> None:
    empty = pd.DataFrame(columns=["method", "task", "tec"])
    scored = control.normalised_scores(empty, ["walker_walk"], "tec")
    assert scored.empty and {"method", "aggregate", "change_pct"} <= set(scored.columns)
