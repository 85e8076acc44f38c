"""Table 3 aggregation of TEC and MSJ (docs/metrics.md §4-§6).

Per run: mean over the final evaluation's episodes of ``tec = alpha tec_work + beta tec_heat``
and of ``msj`` (the per-episode values are in eval.csv). Per task: the mean over seeds,
``Ebar_{m,task}``. Normalised score ``n_{m,task} = 100 Ebar_{m,task} / Ebar_{r2dreamer,task}``;
aggregate ``A_m = mean_task n_{m,task}``; relative change vs R2-Dreamer ``A_m - 100`` (%).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

REFERENCE_METHOD = "r2dreamer"
METRICS = ("tec", "msj")


def final_energy(eval_rows: pd.DataFrame, alpha: float = 1.0, beta: float = 1.0) -> pd.DataFrame:
    """TEC and MSJ of each run's final evaluation (rows at its largest env_frames).

    Args:
        eval_rows: eval.csv rows with tec_work, tec_heat, msj.
        alpha: Weight of the work term |tau qdot| dt (docs/metrics.md §4: 1).
        beta: Weight of the heat term tau^2 dt (1).

    Returns:
        One row per (method, task, seed) with tec and msj (mean over episodes; NaN if not
        measured).
    """
    last = eval_rows.groupby(["method", "task", "seed"])["env_frames"].transform("max")
    final = eval_rows[eval_rows["env_frames"] == last].assign(
        tec=lambda f: alpha * f["tec_work"] + beta * f["tec_heat"]
    )
    return final.groupby(["method", "task", "seed"])[list(METRICS)].mean().reset_index()


def normalised_scores(
    per_task: pd.DataFrame,
    tasks: Sequence[str],
    metric: str,
    reference: str = REFERENCE_METHOD,
) -> pd.DataFrame:
    """Per-task normalisation by the reference method and the cross-task aggregate.

    Args:
        per_task: One row per (method, task) with column `metric` (mean over seeds); absent or
            NaN rows are missing cells.
        tasks: The tasks to aggregate over (Table 3: all six).
        metric: "tec" or "msj".
        reference: Method whose per-task value is 100.

    Returns:
        One row per method with ``aggregate`` (A_m) and ``change_pct`` (A_m - 100), both NaN
        unless every task has a value for the method and for the reference, plus
        ``missing`` (the tasks lacking for this method or the reference, comma-separated).
    """
    table = per_task.pivot_table(index="method", columns="task", values=metric, aggfunc="first")
    table = table.reindex(columns=list(tasks))
    if reference in table.index:
        ref = table.loc[reference]
    else:
        ref = pd.Series(np.nan, index=list(tasks))
    normalised = 100.0 * table / ref
    rows = []
    for method in table.index:
        lacking = [t for t in tasks if not np.isfinite(normalised.loc[method, t])]
        complete = not lacking
        aggregate = float(normalised.loc[method].mean()) if complete else float("nan")
        rows.append(
            {
                "method": method,
                "aggregate": aggregate,
                "change_pct": aggregate - 100.0 if complete else float("nan"),
                "missing": ",".join(lacking),
                "reference_present": reference in table.index
                and bool(np.isfinite(ref.to_numpy(dtype=np.float64)).all()),
            }
        )
    columns = ["method", "aggregate", "change_pct", "missing", "reference_present"]
    return pd.DataFrame(rows, columns=columns)  # columns kept when no method has a value


def paper_change(aggregate: float, reference_aggregate: float) -> float:
    """Relative change implied by the paper's Table 3: ``100 (x_m - x_r2) / x_r2``."""
    return 100.0 * (aggregate - reference_aggregate) / reference_aggregate
