"""The energy-vs-return figure's correlations, by hand."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from phbench.report.figures.energy_return import energy_correlations


def test_energy_correlations_by_hand() -> None:
    energy = pd.DataFrame(
        {
            "method": "a",
            "task": "t",
            "seed": range(4),
            "return": [1.0, 2.0, 3.0, 4.0],
            "tec_work": [2.0, 4.0, 6.0, 8.0],
            "tec": [4.0, 3.0, 2.0, 1.0],
            "msj": [1.0, 2.0, 3.0, 5.0],
        }
    )
    r = energy_correlations(energy)
    assert r["tec_return"] == pytest.approx(-1.0)
    expected = np.corrcoef([2.0, 4.0, 6.0, 8.0], [1.0, 2.0, 3.0, 5.0])[0, 1]
    assert r["tec_work_msj"] == pytest.approx(expected)
    assert energy_correlations(energy.iloc[:2]) == {}
