"""The data of one table, before any formatting: rows, columns, sub-rows and cells.

A table is ordered rows (methods or task groups), columns (tasks or quantities), and, per row,
one or more *stats* shown as sub-rows (e.g. "best of seeds", "mean ± std", "paper"). Its `cells`
DataFrame has one row per (row, stat, column) with ``value, std, low, high, n, status``; status is

- ``ok``: a number;
- ``missing``: no complete run for the cell, or an aggregate (Avg, Table 3) over cells of which
  one has none (never computed from the remaining cells);
- ``n/r``: the paper reports no number here;
- ``n/a``: the quantity does not exist for the run (energy alignment of a method without an
  energy model; the evaluation before the last of a run with one evaluation);
- ``n/m``: the quantity was not measured for the run (diagnostics of a run whose checkpoint was
  gone before they were measured);
- ``n/b``: a difference to a baseline policy whose episodes on the task (for an average: on one
  of its tasks) were never measured;
- ``nan``: the run has the quantity, but it is undefined (a Pearson r of a constant series).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from phbench.report.selection import Protocol

CELL_COLUMNS = ["row", "stat", "column", "value", "std", "low", "high", "n", "status"]
MIN_CI_SEEDS = 3  # fewer seeds in a cell: its seed count is printed instead of an interval


def cell(
    row: str,
    stat: str,
    column: str,
    value: float = np.nan,
    *,
    std: float = np.nan,
    low: float = np.nan,
    high: float = np.nan,
    n: int = 0,
    status: str | None = None,
) -> dict[str, Any]:
    """One cell; status ``ok`` when `value` is finite, else ``missing`` unless given."""
    if status is None:
        status = "ok" if np.isfinite(value) else "missing"
    return {
        "row": row,
        "stat": stat,
        "column": column,
        "value": value,
        "std": std,
        "low": low,
        "high": high,
        "n": n,
        "status": status,
    }


@dataclass
class TableData:
    """Everything needed to render one table, with no formatting decided yet.

    Attributes:
        name: File stem, e.g. "table1_returns".
        title: First sentence of the caption.
        protocol: What the runs ran (budget, frames, model, seeds) and whether it is the paper's.
        rows: Row ids in order (method ids or Table 2 groups).
        row_labels: Row id -> display text.
        columns: Column ids in order (tasks, "avg", or quantities).
        column_labels: Column id -> header text.
        cells: One row per (row, stat, column): value, std, low, high, n, status.
        higher_is_better: Column -> direction, for the columns that take part in bolding.
        decimals: Column -> digits after the point.
        stats: Sub-row ids in order; "paper" is the paper's numbers.
        stat_labels: Sub-row id -> text.
        bold_stat: The stat whose best value is bold.
        bold_axis: "column": best per column among rows; "row": best per row among
            `higher_is_better`'s columns.
        ci_stats: Stats whose cells carry a confidence interval (or, with fewer than
            `MIN_CI_SEEDS` seeds, the seed count).
        missing: (row, column) cells of the bold stat without a complete run.
        notes: Extra sentences for the caption.
        sparse: Leave out a row's sub-row that has no cell, for tables whose stats differ from
            row to row (the machines of the compute table); otherwise every row shows every
            stat, an absent cell as "n/r".
    """

    name: str
    title: str
    protocol: Protocol
    rows: list[str]
    row_labels: dict[str, str]
    columns: list[str]
    column_labels: dict[str, str]
    cells: pd.DataFrame
    higher_is_better: dict[str, bool]
    decimals: dict[str, int]
    stats: list[str] = field(default_factory=lambda: ["ours", "paper"])
    stat_labels: dict[str, str] = field(default_factory=lambda: {"ours": "ours", "paper": "paper"})
    bold_stat: str = "ours"
    bold_axis: str = "column"
    ci_stats: tuple[str, ...] = ()
    missing: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    sparse: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.cells, list):
            self.cells = pd.DataFrame(self.cells, columns=CELL_COLUMNS)
        if not self.missing:
            self.missing = [
                (c.row, c.column)
                for c in self.cells.itertuples(index=False)
                if c.stat == self.bold_stat and c.status == "missing" and c.column != "avg"
            ]

    @property
    def budget(self) -> str:
        return self.protocol.budget

    def cell(self, row: str, stat: str, column: str) -> dict[str, Any]:
        """The cell as a dict (KeyError if absent)."""
        hit = self.cells[
            (self.cells["row"] == row)
            & (self.cells["stat"] == stat)
            & (self.cells["column"] == column)
        ]
        if hit.empty:
            raise KeyError((row, stat, column))
        return hit.iloc[0].to_dict()

    def sub_rows(self) -> list[tuple[str, str]]:
        """(row, stat) of each line of the table, in order: every pair, or with `sparse` only
        the pairs that have a cell."""
        pairs = [(row, stat) for row in self.rows for stat in self.stats]
        if not self.sparse:
            return pairs
        present = set(zip(self.cells["row"], self.cells["stat"], strict=True))
        return [pair for pair in pairs if pair in present]

    def filled(self) -> int:
        """Cells of our stats holding a number (a table with fewer is emptier)."""
        return int(((self.cells["stat"] != "paper") & (self.cells["status"] == "ok")).sum())
