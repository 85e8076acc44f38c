"""Tables of energy and smoothness: Table 3 (TEC and MSJ normalised by R2-Dreamer), the
ablations, the energy alignment of Figure 3, and each method's differences to R2-Dreamer
(docs/metrics.md §4-§7, §9)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from phbench.metrics import control, stats
from phbench.report import catalog
from phbench.report.catalog import PH_METHOD
from phbench.report.selection import Selection
from phbench.report.tabledata import MIN_CI_SEEDS, cell
from phbench.report.tables.cells import (
    MSJ_LABEL,
    MSJ_UNIT,
    avg_cell,
    final_returns,
    run_energy,
    seed_values,
)
from phbench.report.tables.spec import Column, Computed, Context, Stat, TableSpec

SEEDS = "seeds"  # the fewest seeds of a task behind a row's Table 3 numbers
ENERGY_COLUMNS = (
    Column("tec", "TEC", 2, higher_is_better=False),
    Column("tec_change", "TEC vs R2 (%)", 2),
    Column("msj", "MSJ", 2, higher_is_better=False),
    Column("msj_change", "MSJ vs R2 (%)", 2),
)
SEEDS_COLUMN = Column(SEEDS, "Seeds", 0)
ENERGY_STATS = (Stat("ours", "ours", ci=True), Stat("paper", "paper"))


def energy_cells(
    selection: Selection,
    methods: Sequence[str],
    tasks: Sequence[str],
    reference: pd.DataFrame | None,
) -> list[dict[str, Any]]:
    """Table 3 cells (tec, tec_change, msj, msj_change, seeds) for ours and the paper. The
    R2-Dreamer normaliser is read from the selection whether or not it is one of the rows."""
    energy = run_energy(selection, [*methods, control.REFERENCE_METHOD], tasks)
    per_task = energy.groupby(["method", "task"])[list(control.METRICS)].mean().reset_index()
    seeds = energy.groupby("method")["task"].value_counts().groupby("method").min()
    cells: list[dict[str, Any]] = []
    for metric in control.METRICS:
        scored = control.normalised_scores(per_task, tasks, metric).set_index("method")
        base = [energy_seeds(energy, control.REFERENCE_METHOD, t, metric) for t in tasks]
        for method in methods:
            if method in scored.index and np.isfinite(scored.loc[method, "aggregate"]):
                n = int(seeds[method])
                low, high = np.nan, np.nan  # the normaliser itself is 100 by definition
                if method != control.REFERENCE_METHOD and n >= MIN_CI_SEEDS:
                    ours = [energy_seeds(energy, method, t, metric) for t in tasks]
                    low, high = stats.ratio_of_means_ci(ours, base)
                aggregate = scored.loc[method, "aggregate"]
                cells.append(cell(method, "ours", metric, aggregate, low=low, high=high, n=n))
                change = scored.loc[method, "change_pct"]
                cells.append(
                    cell(
                        method,
                        "ours",
                        f"{metric}_change",
                        change,
                        low=low - 100,
                        high=high - 100,
                        n=n,
                    )
                )
            else:
                cells += [cell(method, "ours", c) for c in (metric, f"{metric}_change")]
    for method in methods:
        ran = energy.loc[energy["method"] == method, "task"].nunique() == len(tasks)
        cells.append(cell(method, "ours", SEEDS, float(seeds[method]) if ran else np.nan))
        cells.append(cell(method, "paper", SEEDS, status="n/r"))  # the paper: "several seeds"
    lookup = (
        {}
        if reference is None
        else {
            (r.method, r.metric): float(r.value)
            for r in reference[reference["task"] == "avg"].itertuples(index=False)
        }
    )
    for metric in control.METRICS:
        base = lookup.get((control.REFERENCE_METHOD, metric))
        for method in methods:
            value = lookup.get((method, metric))
            if value is None:
                cells += [
                    cell(method, "paper", c, status="n/r") for c in (metric, f"{metric}_change")
                ]
                continue
            cells.append(cell(method, "paper", metric, value))
            if base is None:
                cells.append(cell(method, "paper", f"{metric}_change", status="n/r"))
            else:
                cells.append(
                    cell(method, "paper", f"{metric}_change", control.paper_change(value, base))
                )
    return cells


def energy_seeds(energy: pd.DataFrame, method: str, task: str, metric: str) -> np.ndarray:
    """(seeds,) values of `metric` of one method and task (`run_energy` rows)."""
    rows = (energy["method"] == method) & (energy["task"] == task)
    return energy.loc[rows, metric].to_numpy(dtype=np.float64)


def table3_cells(context: Context) -> Computed:
    """Cross-task normalised TEC and MSJ, change vs R2-Dreamer, the fewest seeds of a task."""
    return Computed(energy_cells(context.selection, context.rows, context.tasks, context.paper))


TABLE3_ENERGY = TableSpec(
    name="table3_energy",
    compute=table3_cells,
    columns=(*ENERGY_COLUMNS, SEEDS_COLUMN),
    stats=ENERGY_STATS,
    missing="runless",
    reference="table3_energy_smoothness",
    rows_from="table3",
)


def ablation_methods(methods: Sequence[str]) -> list[str]:
    """Rows of the ablation table: R2-Dreamer, then PH-Dreamer's variants (every method config
    built on ph_dreamer, in the experiment's order), then PH-Dreamer itself."""
    variants = [m for m in methods if m != PH_METHOD and catalog.is_variant_of(m, PH_METHOD)]
    rows = [control.REFERENCE_METHOD] if control.REFERENCE_METHOD in methods else []
    return rows + variants + ([PH_METHOD] if PH_METHOD in methods else [])


def ablation_cells(context: Context) -> Computed:
    """Table 3's cells for PH-Dreamer's variants, plus the mean final return over seeds (mean of
    the task means) with its t interval."""
    selection, methods, tasks = context.selection, context.rows, context.tasks
    cells = energy_cells(selection, methods, tasks, context.paper)
    finals = final_returns(selection, methods, tasks)
    for method in methods:
        per_task = [seed_values(finals, method, task) for task in tasks]
        means = [float(v.mean()) if v.size else np.nan for v in per_task]
        n = min(v.size for v in per_task)
        average = avg_cell(method, "ours", means, n=n) | {"column": "return"}
        if average["status"] == "ok" and n >= MIN_CI_SEEDS:
            average["low"], average["high"] = stats.tasks_mean_interval(per_task)
        cells.append(average)
        # The paper reports no returns for the ablations, and only best-of-seeds for the others.
        cells.append(cell(method, "paper", "return", status="n/r"))
    return Computed(cells)


ABLATIONS = TableSpec(
    name="ablations",
    compute=ablation_cells,
    columns=(
        *ENERGY_COLUMNS,
        Column("return", "Return (mean)", 1, higher_is_better=True),
        SEEDS_COLUMN,
    ),
    stats=ENERGY_STATS,
    missing="runless",
    reference="table3_energy_smoothness",
    rows_from="ablations",
    row_order=ablation_methods,
)

ALIGNMENT_COLUMNS = (
    Column("r_current", "r (current)", 3, higher_is_better=True),
    Column("nrmse_current", "NRMSE (current)", 3),
    Column("r_next", "r (post-action)", 3, higher_is_better=True),
    Column("nrmse_next", "NRMSE (post-action)", 3),
)


def alignment_cells(context: Context) -> Computed:
    """Per method with an energy model: Pearson r and NRMSE of the current-state and post-action
    energy predictions against MuJoCo's energy along each run's final evaluation episode; mean
    ± std over seeds (pooled over tasks). The paper reports no numbers (its Figure 3 is
    qualitative)."""
    selection = context.selection
    rows = [m for m in context.rows if any(r.score.get("alignment") for r in selection.of([m]))]
    cells: list[dict[str, Any]] = []
    for method in rows:
        runs = [
            r
            for r in selection.of([method])
            if r.task in context.tasks and r.score.get("alignment")
        ]
        for column in ALIGNMENT_COLUMNS:
            values = np.array(
                [
                    r.score["alignment"][column.id]
                    for r in runs
                    if r.score["alignment"][column.id] is not None
                ],
                dtype=np.float64,
            )
            spread = float(values.std(ddof=1)) if values.size > 1 else np.nan
            mean = float(values.mean()) if values.size else np.nan
            cells.append(cell(method, "ours", column.id, mean, std=spread, n=int(values.size)))
            cells.append(cell(method, "paper", column.id, status="n/r"))
    return Computed(cells, rows=rows, protocol_methods=rows)


ENERGY_ALIGNMENT = TableSpec(
    name="energy_alignment",
    compute=alignment_cells,
    columns=ALIGNMENT_COLUMNS,
    stats=(Stat("ours", "ours: mean ± std over seeds"), Stat("paper", "paper")),
)

DIFFERENCE_COLUMNS = ("return", "tec_work", "tec_heat", "msj")


def run_quantities(selection: Selection, method: str, task: str) -> dict[str, np.ndarray]:
    """Per run of one cell: final return, and TEC work, TEC heat, MSJ of its final evaluation
    (mean over episodes), as arrays over seeds."""
    out: dict[str, list[float]] = {c: [] for c in DIFFERENCE_COLUMNS}
    for record in selection.runs(method, task):
        rows = record.eval[record.eval["env_frames"] == record.eval["env_frames"].max()]
        out["return"].append(float(rows["return"].mean()))
        for column in ("tec_work", "tec_heat", "msj"):
            out[column].append(float(rows[column].mean()))
    return {c: np.asarray(v, dtype=np.float64) for c, v in out.items()}


def difference_cells(context: Context) -> Computed:
    """Each method against R2-Dreamer: the difference in final return, TEC work, TEC heat and
    MSJ (mean over seeds, then over tasks), with its Welch t 95% interval over seeds and, where
    both sides have at least `stats.MIN_BOOTSTRAP_SEEDS` seeds, a percentile bootstrap interval
    (`stats.bootstrap_difference_ci`); below `MIN_CI_SEEDS` seeds on either side the seed count
    instead."""
    base, tasks = control.REFERENCE_METHOD, context.tasks
    rows = [m for m in context.rows if m != base]
    cells: list[dict[str, Any]] = []
    reference = {t: run_quantities(context.selection, base, t) for t in tasks}
    for method in rows:
        quantities = {t: run_quantities(context.selection, method, t) for t in tasks}
        for column in DIFFERENCE_COLUMNS:
            unit = MSJ_UNIT if column == "msj" else 1.0
            ours = [quantities[t][column] / unit for t in tasks]
            theirs = [reference[t][column] / unit for t in tasks]
            usable = all(a.size and np.isfinite(a).all() for a in ours + theirs)
            if not usable:
                cells += [cell(method, stat, column) for stat in ("welch", "bootstrap")]
                continue
            n = min(a.size for a in ours + theirs)
            point = stats.mean_difference(ours, theirs)
            welch = stats.welch_difference_ci(ours, theirs) if n >= MIN_CI_SEEDS else (np.nan,) * 2
            cells.append(cell(method, "welch", column, point, low=welch[0], high=welch[1], n=n))
            if n >= stats.MIN_BOOTSTRAP_SEEDS:
                low, high = stats.bootstrap_difference_ci(ours, theirs, context.bootstrap_reps)
                cells.append(cell(method, "bootstrap", column, point, low=low, high=high, n=n))
            else:
                cells.append(cell(method, "bootstrap", column, n=n, status="missing"))
    return Computed(cells, rows=rows, protocol_methods=[base, *rows])


DIFFERENCES = TableSpec(
    name="differences",
    compute=difference_cells,
    columns=(
        Column("return", "Return"),
        Column("tec_work", "TEC work"),
        Column("tec_heat", "TEC heat"),
        Column("msj", MSJ_LABEL),
    ),
    stats=(
        Stat("welch", "minus {base} [Welch t CI]", ci=True),
        Stat(
            "bootstrap",
            "minus {base} [bootstrap CI] (from {min_bootstrap_seeds} seeds)",
            ci=True,
            optional=True,
        ),
    ),
    # Nothing is bold (no direction is given); the bold stat names whose cells count as missing
    # in the footnote.
    bold_stat="welch",
)
