"""Cells several tables share: the paper's sub-row, averages over tasks, seed means, a run's
final returns and energies, and a number that may be absent or undefined."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from phbench.metrics import control, stats
from phbench.report.selection import Selection
from phbench.report.tabledata import MIN_CI_SEEDS, cell

MSJ_UNIT = 1e6  # tables print MSJ in millions (walker's is 1e7-1e9)
MSJ_LABEL = "MSJ (1e6)"


def paper_cells(
    reference: pd.DataFrame | None,
    methods: Sequence[str],
    columns: Sequence[str],
    with_std: bool = False,
) -> list[dict[str, Any]]:
    """The "paper" sub-row of a table with a column per task (and Avg); ``n/r`` where the paper
    reports no number."""
    lookup = (
        {}
        if reference is None
        else {(r.method, r.task): r for r in reference.itertuples(index=False)}
    )
    tasks = [c for c in columns if c != "avg"]
    paper_tasks = (
        {r.task for r in reference.itertuples(index=False)} if reference is not None else set()
    )
    cells = []
    for method in methods:
        for column in columns:
            hit = lookup.get((method, column))
            if column == "avg" and set(tasks) != paper_tasks - {"avg"}:
                # The paper's average is over its own tasks: over the table's tasks instead,
                # from its per-task numbers, so the Avg column compares like with like.
                values = [lookup.get((method, t)) for t in tasks]
                if all(v is not None for v in values):
                    cells.append(avg_cell(method, "paper", [float(v.value) for v in values]))
                else:
                    cells.append(cell(method, "paper", column, status="n/r"))
                continue
            if hit is None:
                cells.append(cell(method, "paper", column, status="n/r"))
                continue
            spread = (
                float(hit.std) if with_std and pd.notna(getattr(hit, "std", np.nan)) else np.nan
            )
            cells.append(cell(method, "paper", column, float(hit.value), std=spread))
    return cells


def avg_cell(row: str, stat: str, values: Sequence[float], n: int = 0) -> dict[str, Any]:
    """The Avg column's cell: the mean of `values`, ``missing`` if any is not finite."""
    # A row with a missing cell gets no average: averaging the rest would compare rows over
    # different task sets.
    if values and all(np.isfinite(v) for v in values):
        return cell(row, stat, "avg", float(np.mean(values)), n=n)
    return cell(row, stat, "avg", status="missing")


def final_returns(selection: Selection, methods: Sequence[str], tasks: Sequence[str]):
    """One row per run of `methods` x `tasks`: method, task, seed, final_return."""
    rows = [
        {
            "method": r.method,
            "task": r.task,
            "seed": r.seed,
            "final_return": r.score["final_return"],
        }
        for r in selection.records
        if r.method in methods and r.task in tasks and r.score["final_return"] is not None
    ]
    return pd.DataFrame(rows, columns=["method", "task", "seed", "final_return"])


def seed_values(finals: pd.DataFrame, method: str, task: str) -> np.ndarray:
    """(seeds,) final returns of one cell of a `final_returns` frame."""
    rows = (finals["method"] == method) & (finals["task"] == task)
    return finals.loc[rows, "final_return"].to_numpy(dtype=np.float64)


def mean_cells(
    summary: pd.DataFrame, method: str, tasks: Sequence[str], columns: Sequence[str]
) -> list[dict[str, Any]]:
    """The "mean ± std" sub-row of one method: per task the mean and std (ddof 1) over seeds of
    `summary` (`returns.across_seeds`, indexed by method and task); Avg the mean of the task
    means. ``nan`` where a run's return is not finite."""
    cells, means = [], []
    for task in tasks:
        if (method, task) not in summary.index:
            cells.append(cell(method, "mean", task))
            means.append(np.nan)
            continue
        row = summary.loc[(method, task)]
        mean = float(row["mean"])
        status = None if np.isfinite(mean) else "nan"
        cells.append(
            cell(
                method,
                "mean",
                task,
                mean,
                std=float(row["std"]),
                n=int(row["n_seeds"]),
                status=status,
            )
        )
        means.append(mean)
    if "avg" in columns:
        cells.append(avg_cell(method, "mean", means))
    return cells


def tasks_mean_cell(row: str, stat: str, column: str, per_task: list[np.ndarray]) -> dict[str, Any]:
    """The mean over tasks of the seed means (`stats.mean`) with its Welch-Satterthwaite t
    interval from `MIN_CI_SEEDS` seeds a task (the seed count below); ``missing`` where a task
    has no run."""
    fewest = min((v.size for v in per_task), default=0)
    if fewest == 0:
        return cell(row, stat, column, status="missing")
    low, high = stats.tasks_mean_interval(per_task) if fewest >= MIN_CI_SEEDS else (np.nan,) * 2
    return cell(row, stat, column, stats.mean(per_task), low=low, high=high, n=fewest)


def number_cell(row: str, stat: str, column: str, value: float | None, **extra):
    """A run's quantity: ``n/a`` if the run has none (None), ``nan`` if it is not finite."""
    if value is None:
        return cell(row, stat, column, status="n/a")
    value = float(value)
    return cell(row, stat, column, value, status=None if np.isfinite(value) else "nan", **extra)


def run_energy(selection: Selection, methods: Sequence[str], tasks: Sequence[str]):
    """TEC and MSJ of each run's final evaluation (`control.final_energy`), one row per run."""
    pieces = [
        control.final_energy(r.eval)
        for r in selection.records
        if r.method in methods and r.task in tasks and len(r.eval)
    ]
    columns = ["method", "task", "seed", *control.METRICS]
    return pd.concat(pieces, ignore_index=True) if pieces else pd.DataFrame(columns=columns)


def difference_cell(
    row: str, stat: str, column: str, ours: list[np.ndarray], theirs: list[np.ndarray]
) -> dict[str, Any]:
    """Mean over the column's tasks of (seed mean - policy mean), with the Welch t interval
    where both sides have a spread and there are `MIN_CI_SEEDS` seeds; ``missing`` for a task
    without a run, ``n/b`` for a task without the policy's episodes."""
    if not all(a.size for a in ours):
        return cell(row, stat, column)  # a task without a run
    if not all(b.size for b in theirs):
        return cell(row, stat, column, status="n/b")
    if not all(np.isfinite(x).all() for x in ours + theirs):
        return cell(row, stat, column, status="nan")
    n = min(a.size for a in ours)
    low, high = (
        stats.welch_difference_ci(ours, theirs)
        if n >= MIN_CI_SEEDS and min(b.size for b in theirs) >= 2
        else (np.nan, np.nan)
    )
    point = stats.mean_difference(ours, theirs)
    return cell(row, stat, column, point, low=low, high=high, n=n)
