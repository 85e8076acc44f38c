"""Tables of returns: Table 1's two halves (final and imagined returns) and the final return
against the policies that learn nothing (docs/metrics.md §1, §2, §9)."""

from __future__ import annotations

from typing import Any

import numpy as np

from phbench.metrics import imagination, returns, stats
from phbench.report import catalog, trivial_policies
from phbench.report.tabledata import MIN_CI_SEEDS, cell
from phbench.report.tables.cells import (
    avg_cell,
    difference_cell,
    final_returns,
    mean_cells,
    paper_cells,
    seed_values,
    tasks_mean_cell,
)
from phbench.report.tables.spec import Computed, Context, Stat, TableSpec, TaskColumns
from phbench.rundir import score_stats


def iqm_cell(
    method: str, column: str, per_task: list[np.ndarray], bootstrap_reps: int
) -> dict[str, Any]:
    """IQM [stratified-bootstrap CI] of a cell with at least `stats.MIN_BOOTSTRAP_SEEDS` seeds
    per task; a missing cell (the sub-row is dropped where none has them) below that."""
    fewest = min(v.size for v in per_task)
    if fewest < stats.MIN_BOOTSTRAP_SEEDS:
        return cell(method, "iqm", column, n=fewest, status="missing")
    low, high = stats.stratified_bootstrap_ci(per_task, stats.iqm, reps=bootstrap_reps)
    return cell(method, "iqm", column, stats.iqm(per_task), low=low, high=high, n=fewest)


def final_return_cells(context: Context) -> Computed:
    """Per method and task: mean ± std over seeds (ddof 1); the mean with its Student-t 95%
    interval (Avg: the mean of the task means, Welch-Satterthwaite interval); from
    `stats.MIN_BOOTSTRAP_SEEDS` seeds, the IQM with its stratified-bootstrap 95% interval; best
    of seeds (the paper's statistic; Avg = mean over tasks); the paper's numbers."""
    methods, tasks, columns = context.rows, context.tasks, context.task_columns
    finals = final_returns(context.selection, methods, tasks)
    summary = returns.across_seeds(finals).set_index(["method", "task"])
    cells: list[dict[str, Any]] = []
    for method in methods:
        per_task: list[np.ndarray] = []
        cells += mean_cells(summary, method, tasks, columns)
        for task in tasks:
            values = seed_values(finals, method, task)
            per_task.append(values)
            if not values.size:
                cells += [cell(method, s, task) for s in ("t", "best", "iqm")]
                continue
            n = values.size
            cells.append(cell(method, "best", task, float(values.max()), n=n))
            low, high = stats.t_interval(values) if n >= MIN_CI_SEEDS else (np.nan, np.nan)
            cells.append(cell(method, "t", task, float(values.mean()), low=low, high=high, n=n))
            cells.append(iqm_cell(method, task, [values], context.bootstrap_reps))
        if "avg" in columns:
            fewest = min((v.size for v in per_task), default=0)
            cells.append(
                avg_cell(method, "best", [v.max() if v.size else np.nan for v in per_task])
            )
            cells.append(tasks_mean_cell(method, "t", "avg", per_task))
            if fewest == 0:
                cells.append(cell(method, "iqm", "avg", status="missing"))
            else:
                cells.append(iqm_cell(method, "avg", per_task, context.bootstrap_reps))
    cells += paper_cells(context.paper, methods, columns)
    return Computed(cells)


TABLE1_RETURNS = TableSpec(
    name="table1_returns",
    compute=final_return_cells,
    columns=TaskColumns(decimals=1, higher_is_better=True),
    stats=(
        Stat("mean", "ours: mean ± std"),
        Stat("t", "ours: mean [95% t CI]", ci=True),
        Stat(
            "iqm",
            "ours: IQM [95% bootstrap CI] (from {min_bootstrap_seeds} seeds)",
            ci=True,
            optional=True,
        ),
        Stat("best", "ours: best of seeds (the paper's statistic)"),
        Stat("paper", "paper: best of seeds"),
    ),
    bold_stat="mean",
    reference="table1_returns",
    rows_from="table1",
)


def imagined_cells(context: Context) -> Computed:
    """Per method and task: the imagined reward on the episode scale (pooled over updates and
    seeds, mean ± std ddof 1), training-episode returns in the same window, the imagination
    fidelity gap ``G_final - mean(rho)``, the paper's numbers; Avg = mean over tasks."""
    columns = context.task_columns
    cells: list[dict[str, Any]] = []
    for method in context.rows:
        means: dict[str, list[float]] = {"imagined": [], "training": [], "gap": []}
        for task in context.tasks:
            runs = context.selection.runs(method, task)
            for stat, key in (("imagined", "imagined"), ("training", "training_returns")):
                mean, spread, count = score_stats.pooled(r.score[key] for r in runs)
                seeds = sum(1 for r in runs if r.score[key]["n"])
                cells.append(cell(method, stat, task, mean, std=spread, n=seeds))
                means[stat].append(mean)
            finals = [r.score["final_return"] for r in runs if r.score["final_return"] is not None]
            imagined = means["imagined"][-1]
            gap = (
                imagination.fidelity_gap(float(np.mean(finals)), imagined)
                if finals and np.isfinite(imagined)
                else np.nan
            )
            cells.append(cell(method, "gap", task, gap, n=len(finals)))
            means["gap"].append(gap)
        if "avg" in columns:
            for stat, values in means.items():
                cells.append(avg_cell(method, stat, values))
    cells += paper_cells(context.paper, context.rows, columns, True)
    return Computed(cells)


TABLE1_IMAGINED = TableSpec(
    name="table1_imagined",
    compute=imagined_cells,
    columns=TaskColumns(decimals=1, higher_is_better=True),
    stats=(
        Stat("imagined", "ours: imagined reward"),
        Stat("training", "ours: training returns"),
        Stat("gap", "ours: fidelity gap G - rho"),
        Stat("paper", "paper"),
    ),
    bold_stat="imagined",
    reference="table1_imagined",
    rows_from="table1",
)


def baselines_sentences(context: Context) -> list[dict[str, str]]:
    """Per task with baseline episodes: the policies' mean ± std returns, for a caption."""
    out = []
    for task in context.tasks:
        parts = []
        for policy, text in trivial_policies.POLICIES.items():
            values = trivial_policies.returns_of(context.policy_returns, task, policy)
            if values.size:
                spread = f" ± {values.std(ddof=1):.1f}" if values.size > 1 else ""
                episodes = f"{values.size} episode{'s' if values.size > 1 else ''}"
                parts.append(f"{text} {values.mean():.1f}{spread} ({episodes})")
        if parts:
            out.append({"task": catalog.task_label(task), "policies": ", ".join(parts)})
    return out


def versus_baselines_cells(context: Context) -> Computed:
    """Per method: mean ± std over seeds, and per policy the mean over seeds minus the policy's
    mean over its episodes with a 95% Welch t interval, seeds against episodes (Avg: the mean
    difference over tasks). Below `MIN_CI_SEEDS` seeds the seed count instead of the interval,
    and no interval against a single baseline episode; ``n/b`` where a task has no episodes of
    the policy."""
    methods, tasks, columns = context.rows, context.tasks, context.task_columns
    finals = final_returns(context.selection, methods, tasks)
    summary = returns.across_seeds(finals).set_index(["method", "task"])
    policy_returns = {
        p: {t: trivial_policies.returns_of(context.policy_returns, t, p) for t in tasks}
        for p in trivial_policies.POLICIES
    }
    # Each column's tasks: a task's own, and all of them for the average.
    column_tasks = {t: [t] for t in tasks} | ({"avg": list(tasks)} if "avg" in columns else {})
    cells: list[dict[str, Any]] = []
    for method in methods:
        ours = {t: seed_values(finals, method, t) for t in tasks}
        cells += mean_cells(summary, method, tasks, columns)
        for policy, theirs in policy_returns.items():
            cells += [
                difference_cell(
                    method, policy, column, [ours[t] for t in used], [theirs[t] for t in used]
                )
                for column, used in column_tasks.items()
            ]
    single = [
        f"{text} on {catalog.task_label(t)}"
        for p, text in trivial_policies.POLICIES.items()
        for t in tasks
        if policy_returns[p][t].size == 1
    ]
    facts = {"single": ", ".join(single), "baselines_on": baselines_sentences(context)}
    return Computed(cells, facts=facts)


VERSUS_BASELINES = TableSpec(
    name="versus_baselines",
    compute=versus_baselines_cells,
    columns=TaskColumns(decimals=1),  # differences to fixed policies: no row is the best
    stats=(
        Stat("mean", "final return: mean ± std"),
        *(
            Stat(p, f"minus {text} [Welch t CI]", ci=True)
            for p, text in trivial_policies.POLICIES.items()
        ),
    ),
    # Nothing is bold; a run-less cell of the bold stat is named in the footnote.
    bold_stat="mean",
)
