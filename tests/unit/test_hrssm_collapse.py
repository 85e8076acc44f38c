"""reproduce/hrssm_collapse.py: the HRSSM card's side-by-side table, from the kept rows."""

from __future__ import annotations

import pandas as pd
import pytest

from tests.helpers import REPO
from tests.scripts import load_script


@pytest.fixture()
def script(monkeypatch):
    monkeypatch.chdir(REPO)
    return load_script("hrssm_collapse")


def test_the_table_holds_each_runs_means_and_share_below_the_floor(script) -> None:
    official = pd.read_csv(script.OFFICIAL)
    ours = pd.read_csv(script.OURS)
    (row,) = script.table([0, 100]).splitlines()[2:]
    cells = [c.strip() for c in row.strip("|").split("|")]
    first = official[official["update_count"] <= 100]  # updates 0-99, counted from 1 there
    assert cells[0] == "0-100"
    assert float(cells[1]) == pytest.approx(first["kl"].mean(), abs=5e-4)
    assert cells[6] == f"{(first['kl'] < 1).mean():.0%}"
    mine = ours[ours["step"] < 100]
    assert float(cells[7]) == pytest.approx(mine["train/wm/kl_raw"].mean(), abs=5e-4)
    assert cells[12] == f"{(mine['train/wm/kl_raw'] < 1).mean():.0%}"


def test_a_range_one_run_did_not_reach_says_so(script) -> None:
    (row,) = script.table([900, 992]).splitlines()[2:]
    assert "(not run)" in row.split("|")[2]  # the official run stopped at 882 updates
