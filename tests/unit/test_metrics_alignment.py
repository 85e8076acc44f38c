"""Pearson r and NRMSE of the energy predictions, with NaN steps ignored."""

import numpy as np
import pytest

from phbench.metrics import alignment


def test_perfect_and_affine_predictions() -> None:
    true = np.array([1.0, 2.0, 4.0, 3.0])
    assert alignment.pearson_r(true, true) == pytest.approx(1.0)
    assert alignment.nrmse(true, true) == 0.0
    assert alignment.pearson_r(true, 2 * true + 1) == pytest.approx(1.0)


def test_nrmse_hand_computed_with_nans() -> None:
    true = np.array([np.nan, 0.0, 2.0, 4.0])
    pred = np.array([7.0, 1.0, 2.0, np.nan])  # valid pairs: (0, 1), (2, 2)
    # RMSE = sqrt((1 + 0) / 2); std of [0, 2] (ddof 0) = 1.
    assert alignment.nrmse(true, pred) == pytest.approx(np.sqrt(0.5))
    assert alignment.pearson_r(true, pred) == pytest.approx(1.0)


def test_next_prediction_is_compared_one_step_later() -> None:
    true = np.array([np.nan, 1.0, 3.0, 2.0, 5.0])
    probes = {
        "energy_true": true,
        "energy_pred_current": true,
        "energy_pred_next": np.append(true[1:], np.nan),  # a perfect post-action predictor
    }
    out = alignment.alignment_metrics(probes)
    assert out["nrmse_current"] == 0.0 and out["nrmse_next"] == 0.0
    assert out["r_next"] == pytest.approx(1.0)


def test_undefined_cases_are_nan() -> None:
    assert np.isnan(alignment.pearson_r(np.ones(4), np.arange(4.0)))
    assert np.isnan(alignment.nrmse(np.array([np.nan]), np.array([1.0])))
