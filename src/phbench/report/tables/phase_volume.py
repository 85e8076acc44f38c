"""Table 2: the log phase volume of h^phys per task group, R2-Dreamer against PH-Dreamer
(docs/metrics.md §3)."""

from __future__ import annotations

from typing import Any

import numpy as np

from phbench.metrics import control, phase_volume
from phbench.report.catalog import PH_METHOD
from phbench.report.tabledata import cell
from phbench.report.tables.spec import Column, Computed, Context, TableSpec


def _lpv(record, key: str, source: str) -> tuple[float, str | None]:
    """(LPV, None) of one run's state space, or (NaN, why not) naming the run."""
    entry = (record.score["lpv"].get(source) or {}).get(key)
    if entry is None:
        return np.nan, None  # not recorded (e.g. no shared trajectories for this run)
    if entry["value"] is None:
        return np.nan, f"{record.name} {key} ({record.folder}): {entry['error']}"
    return float(entry["value"]), None


def phase_volume_cells(context: Context) -> Computed:
    """Per task group: LPV of each model (mean over seeds, then over the group's tasks),
    Delta S (%), the difference in nats, and LPV of PH-Dreamer's projected x (ours only). A
    run whose LPV cannot be computed is left out of its cell and named in the caption."""
    selection, tasks = context.selection, context.tasks
    baseline, method = control.REFERENCE_METHOD, PH_METHOD
    compared = [r for t in tasks for m in (baseline, method) for r in selection.runs(m, t)]
    # One source for the whole table: the shared trajectories of docs/metrics.md §3 once any run
    # has them (runs without are then missing), else each run's own final-evaluation episode.
    source = "shared" if any("shared" in r.score["lpv"] for r in compared) else "own"
    per_task: dict[str, dict[str, float]] = {baseline: {}, method: {}, "ph_x": {}}
    seeds: dict[str, dict[str, int]] = {baseline: {}, method: {}, "ph_x": {}}
    used: set[int] = set()
    problems: list[str] = []
    for task in tasks:
        for model, key, runs_of in (
            (baseline, "deter_phys", baseline),
            (method, "deter_phys", method),
            ("ph_x", "ph_x", method),
        ):
            values = []
            for record in selection.runs(runs_of, task):
                value, problem = _lpv(record, key, source)
                if problem:
                    problems.append(problem)
                if np.isfinite(value):
                    values.append(value)
                    used.add(record.score["lpv"][source][key]["components"])
            per_task[model][task] = float(np.mean(values)) if values else np.nan
            seeds[model][task] = len(values)
    groups = {
        g: tuple(t for t in members if t in tasks)
        for g, members in phase_volume.TASK_GROUPS.items()
        if set(members) & set(tasks)
    }
    cells: list[dict[str, Any]] = []
    lpv: dict[str, dict[str, float]] = {}
    for model, values in per_task.items():
        lpv[model] = {
            g: float(np.mean([values[t] for t in members]))
            if all(np.isfinite(values[t]) for t in members)
            else np.nan
            for g, members in groups.items()
        }
    for group, members in groups.items():
        for model, column in ((baseline, "r2dreamer"), (method, "ph_dreamer"), ("ph_x", "ph_x")):
            n = min(seeds[model][t] for t in members)
            cells.append(cell(group, "ours", column, lpv[model][group], n=n))
        if np.isfinite(lpv[baseline][group]) and np.isfinite(lpv[method][group]):
            pct, nats = phase_volume.reduction(lpv[baseline][group], lpv[method][group])
            cells += [cell(group, "ours", "delta_s", pct), cell(group, "ours", "nats", nats)]
        else:
            cells += [cell(group, "ours", c) for c in ("delta_s", "nats")]
    cells += _paper_cells(context, groups)
    partial = {g: m for g, m in groups.items() if m != phase_volume.TASK_GROUPS[g]}
    facts = {
        "burn_in": phase_volume.BURN_IN,
        "own_episodes": source == "own",
        "partial": [
            {
                "group": phase_volume.GROUP_LABELS[g],
                "ours": ", ".join(members),
                "theirs": ", ".join(phase_volume.TASK_GROUPS[g]),
            }
            for g, members in partial.items()
        ],
        "fewer_components": bool(used) and used != {phase_volume.COMPONENTS},
        "used": sorted(used),
        "components": phase_volume.COMPONENTS,
        "problems": "; ".join(problems),
    }
    row_labels = {
        g: phase_volume.GROUP_LABELS[g].split(" (")[0] + f" ({', '.join(partial[g])}, ours)"
        if g in partial
        else phase_volume.GROUP_LABELS[g]
        for g in groups
    }
    return Computed(
        cells,
        rows=list(groups),
        row_labels=row_labels,
        protocol_methods=[baseline, method],
        facts=facts,
    )


def _paper_cells(context: Context, groups) -> list[dict[str, Any]]:
    """The paper's LPVs and Delta S per group (it reports no nats, derived here, and no LPV_x)."""
    cells = []
    for group in groups:
        values = {}
        if context.paper is not None:
            paper = context.paper
            for r in paper[paper["task"] == group].itertuples(index=False):
                values[r.method if r.metric == "log_phase_volume" else "delta_s"] = float(r.value)
        for column in ("r2dreamer", "ph_dreamer", "delta_s"):
            cells.append(
                cell(group, "paper", column, values[column])
                if column in values
                else cell(group, "paper", column, status="n/r")
            )
        if "r2dreamer" in values and "ph_dreamer" in values:
            cells.append(cell(group, "paper", "nats", values["r2dreamer"] - values["ph_dreamer"]))
        else:
            cells.append(cell(group, "paper", "nats", status="n/r"))
        cells.append(cell(group, "paper", "ph_x", status="n/r"))
    return cells


TABLE2_PHASE_VOLUME = TableSpec(
    name="table2_phase_volume",
    compute=phase_volume_cells,
    columns=(
        Column("r2dreamer", "{base}", 3, higher_is_better=False),
        Column("ph_dreamer", "{ph}", 3, higher_is_better=False),
        Column("delta_s", "Delta S (%)", 2),
        Column("nats", "Delta (nats)", 3),
        Column("ph_x", "{ph} LPV_x", 3),
    ),
    bold_axis="row",
    reference="table2_phase_volume",
)
