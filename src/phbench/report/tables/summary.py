"""The study's one-row-per-method summary: final return, its difference to random actions, and
TEC and MSJ normalised by R2-Dreamer (docs/metrics.md §9)."""

from __future__ import annotations

from typing import Any

from phbench.report import trivial_policies
from phbench.report.tabledata import cell
from phbench.report.tables.cells import (
    difference_cell,
    final_returns,
    seed_values,
    tasks_mean_cell,
)
from phbench.report.tables.energy import energy_cells
from phbench.report.tables.spec import Column, Computed, Context, Stat, TableSpec


def summary_cells(context: Context) -> Computed:
    """Per method: the final return with its t interval, its difference to the random-action
    policy (Welch t), and TEC and MSJ normalised by R2-Dreamer (delta-method intervals), each
    averaged over the tasks where there are several."""
    selection, methods, tasks = context.selection, context.rows, context.tasks
    finals = final_returns(selection, methods, tasks)
    random = [trivial_policies.returns_of(context.policy_returns, t, "random") for t in tasks]
    energy = {
        (c["row"], c["column"]): c
        for c in energy_cells(selection, methods, tasks, None)
        if c["stat"] == "ours" and c["column"] in ("tec", "msj")
    }
    cells: list[dict[str, Any]] = []
    for method in methods:
        per_task = [seed_values(finals, method, t) for t in tasks]
        cells.append(tasks_mean_cell(method, "ours", "return", per_task))
        versus = difference_cell(method, "random", "vs_random", per_task, random)
        cells.append(versus | {"stat": "ours"})
        for column in ("tec", "msj"):
            cells.append(energy.get((method, column), cell(method, "ours", column)))
    return Computed(cells)


SUMMARY = TableSpec(
    name="summary",
    compute=summary_cells,
    columns=(
        Column("return", "Return [95% t CI]"),
        Column("vs_random", "minus random [95% Welch t CI]"),
        Column("tec", "TEC [95% CI]"),
        Column("msj", "MSJ [95% CI]"),
    ),
    stats=(Stat("ours", "ours", ci=True),),
    missing="runless",
)
