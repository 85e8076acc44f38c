"""Final returns, across-seed statistics and learning curves from eval rows."""

import numpy as np
import pandas as pd
import pytest

from phbench.metrics import returns


def _eval(rows: list[tuple]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=["method", "task", "seed", "env_frames", "episode", "return"])


EVAL = _eval(
    [
        ("a", "t", 0, 0, 0, 0.0),
        ("a", "t", 0, 0, 1, 2.0),
        ("a", "t", 0, 100, 0, 10.0),
        ("a", "t", 0, 100, 1, 20.0),
        ("a", "t", 1, 0, 0, 4.0),
        ("a", "t", 1, 50, 0, 30.0),  # seed 1 stopped at 50
    ]
)


def test_final_return_is_mean_of_last_evaluation() -> None:
    final = returns.final_returns(EVAL).set_index("seed")
    assert final.loc[0, "final_return"] == 15.0 and final.loc[0, "episodes"] == 2
    assert final.loc[0, "final_return_std"] == pytest.approx(np.sqrt(50.0))  # ddof 1
    assert final.loc[0, "env_frames"] == 100
    assert final.loc[1, "final_return"] == 30.0 and final.loc[1, "env_frames"] == 50


def test_across_seeds_best_mean_std() -> None:
    out = returns.across_seeds(returns.final_returns(EVAL)).iloc[0]
    assert (out["best"], out["mean"], out["n_seeds"]) == (30.0, 22.5, 2)
    assert out["std"] == pytest.approx(np.std([15.0, 30.0], ddof=1))


def test_learning_curves_interpolate_without_extrapolating() -> None:
    curves = returns.learning_curves(EVAL, returns.frame_grid(100, 5))  # 0, 25, 50, 75, 100
    seed0 = curves[curves["seed"] == 0]
    assert seed0["env_frames"].tolist() == [0, 25, 50, 75, 100]
    np.testing.assert_allclose(seed0["return"], [1.0, 4.5, 8.0, 11.5, 15.0])
    seed1 = curves[curves["seed"] == 1]
    assert seed1["env_frames"].tolist() == [0, 25, 50]
    np.testing.assert_allclose(seed1["return"], [4.0, 17.0, 30.0])


def test_curve_bands_below_five_seeds_are_t_intervals() -> None:
    curves = pd.DataFrame(
        {
            "method": "a",
            "task": "t",
            "seed": [0, 0, 1, 1, 1],
            "env_frames": [0.0, 50.0, 0.0, 50.0, 100.0],
            "return": [0.0, 0.0, 1.0, 1.0, 3.0],
        }
    )
    bands = returns.curve_bands(curves).set_index("env_frames")
    assert bands.loc[0.0, "mean"] == 0.5 and bands.loc[0.0, "n_seeds"] == 2
    assert set(bands["band"]) == {"t"}
    # Two seeds 0 and 1: mean 0.5, std sqrt(1/2), t(1 df, 97.5%) = 12.706: 0.5 +/- 6.353.
    half = 12.706204736174707 * np.sqrt(0.5) / np.sqrt(2)
    assert bands.loc[50.0, "low"] == pytest.approx(0.5 - half)
    assert bands.loc[50.0, "high"] == pytest.approx(0.5 + half)
    # Only seed 1 reaches 100 frames: no interval from one seed.
    assert bands.loc[100.0, "mean"] == 3.0 and np.isnan(bands.loc[100.0, "low"])


def test_curve_bands_from_five_seeds_are_the_exact_bootstrap() -> None:
    curves = pd.DataFrame(
        {
            "method": "a",
            "task": "t",
            "seed": range(5),
            "env_frames": 0.0,
            "return": [0.0, 0.0, 0.0, 0.0, 1.0],
        }
    )
    (band,) = returns.curve_bands(curves).itertuples()
    # The resampled mean is k/5 with k ~ Binomial(5, 1/5): P(k = 0) = 0.328 > 2.5%, and
    # P(k <= 2) = 0.942 < 97.5% <= P(k <= 3) = 0.993.
    assert band.band == "bootstrap" and (band.low, band.high) == (0.0, pytest.approx(0.6))
