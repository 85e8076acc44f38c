"""The table builders: from a `Selection` of compact scores to `TableData` (docs/metrics.md).

Every builder takes the selection, the rows (methods, in the experiment's order) and the columns
(tasks), and the paper's numbers; it computes each cell from the runs' compact scores with the
`phbench.metrics` functions and leaves formatting to `phbench.results.tables`. A cell without a
complete run is ``missing``, never filled or averaged over what remains.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from phbench.metrics import control, imagination, phase_volume, returns, stats
from phbench.results import baselines, catalog
from phbench.results.catalog import PH_METHOD
from phbench.results.selection import Selection
from phbench.results.tabledata import MIN_CI_SEEDS, TableData, cell
from phbench.rundir import manifest, records, score_stats, scores

REFERENCE_FILES = {
    "table1_returns": "table1_returns.csv",
    "table1_imagined": "table1_imagined.csv",
    "table2_phase_volume": "table2_phase_volume.csv",
    "table3_energy_smoothness": "table3_energy_smoothness.csv",
}


def load_reference(reference_dir: Path | str | None) -> dict[str, pd.DataFrame]:
    """The paper's numbers (results/reference/*.csv); {} when `reference_dir` is None."""
    if reference_dir is None:
        return {}
    out = {}
    for name, file in REFERENCE_FILES.items():
        path = Path(reference_dir) / file
        if path.exists():
            out[name] = pd.read_csv(path)
    return out


def _labels(methods: Sequence[str]) -> dict[str, str]:
    return {m: catalog.display_name(m) for m in methods}


def _columns(tasks: Sequence[str]) -> list[str]:
    # One task: its column is its own average; the paper's Avg column only with several.
    return [*tasks, "avg"] if len(tasks) > 1 else list(tasks)


def _column_labels(columns: Sequence[str]) -> dict[str, str]:
    return {c: catalog.task_label(c) for c in columns}


def _paper_cells(
    reference: pd.DataFrame | None,
    methods: Sequence[str],
    columns: Sequence[str],
    with_std: bool = False,
) -> list[dict[str, Any]]:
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
                    cells.append(_avg_cell(method, "paper", [float(v.value) for v in values]))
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


def _avg_cell(row: str, stat: str, values: Sequence[float], n: int = 0) -> dict[str, Any]:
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


def _seed_values(finals: pd.DataFrame, method: str, task: str) -> np.ndarray:
    """(seeds,) final returns of one cell of a `final_returns` frame."""
    rows = (finals["method"] == method) & (finals["task"] == task)
    return finals.loc[rows, "final_return"].to_numpy(dtype=np.float64)


def _mean_cells(
    summary: pd.DataFrame, method: str, tasks: Sequence[str], columns: Sequence[str]
) -> list[dict[str, Any]]:
    """The "mean ± std" sub-row of one method (Table 1, `versus_baselines`): per task the mean
    and std (ddof 1) over seeds of `summary` (`returns.across_seeds`, indexed by method and
    task); Avg the mean of the task means. ``nan`` where a run's return is not finite."""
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
        cells.append(_avg_cell(method, "mean", means))
    return cells


def table1_returns(
    selection: Selection,
    methods: Sequence[str],
    tasks: Sequence[str],
    reference: dict[str, pd.DataFrame] | None = None,
    bootstrap_reps: int = stats.BOOTSTRAP_REPS,
) -> TableData:
    """Table 1, upper half: final evaluation return (docs/metrics.md §1, §9).

    Sub-rows: mean ± std over seeds (ddof 1); the mean with its Student-t 95% interval (Avg: the
    mean of the task means, Welch-Satterthwaite interval); from `stats.MIN_BOOTSTRAP_SEEDS`
    seeds, the IQM with its stratified-bootstrap 95% interval (the sub-row is left out when no
    cell has that many); best of seeds (the paper's statistic; Avg = mean over tasks); the
    paper's numbers.
    """
    finals = final_returns(selection, methods, tasks)
    summary = returns.across_seeds(finals).set_index(["method", "task"])
    columns = _columns(tasks)
    cells: list[dict[str, Any]] = []
    for method in methods:
        per_task: list[np.ndarray] = []
        cells += _mean_cells(summary, method, tasks, columns)
        for task in tasks:
            values = _seed_values(finals, method, task)
            per_task.append(values)
            if not values.size:
                cells += [cell(method, s, task) for s in ("t", "best", "iqm")]
                continue
            n = values.size
            cells.append(cell(method, "best", task, float(values.max()), n=n))
            low, high = stats.t_interval(values) if n >= MIN_CI_SEEDS else (np.nan, np.nan)
            cells.append(cell(method, "t", task, float(values.mean()), low=low, high=high, n=n))
            cells.append(_iqm_cell(method, task, [values], bootstrap_reps))
        if "avg" in columns:
            fewest = min((v.size for v in per_task), default=0)
            cells.append(
                _avg_cell(method, "best", [v.max() if v.size else np.nan for v in per_task])
            )
            if fewest == 0:
                cells += [cell(method, s, "avg", status="missing") for s in ("t", "iqm")]
            else:
                low, high = (
                    stats.tasks_mean_interval(per_task)
                    if fewest >= MIN_CI_SEEDS
                    else (np.nan, np.nan)
                )
                point = stats.mean(per_task)
                cells.append(cell(method, "t", "avg", point, low=low, high=high, n=fewest))
                cells.append(_iqm_cell(method, "avg", per_task, bootstrap_reps))
    cells += _paper_cells((reference or {}).get("table1_returns"), methods, columns)
    with_iqm = any(c["stat"] == "iqm" and c["status"] == "ok" for c in cells)
    if not with_iqm:
        cells = [c for c in cells if c["stat"] != "iqm"]
    return TableData(
        name="table1_returns",
        title="Final evaluation return (higher is better)",
        protocol=selection.protocol(methods),
        rows=list(methods),
        row_labels=_labels(methods),
        columns=columns,
        column_labels=_column_labels(columns),
        cells=cells,
        higher_is_better=dict.fromkeys(columns, True),
        decimals=dict.fromkeys(columns, 1),
        stats=["mean", "t", *(["iqm"] if with_iqm else []), "best", "paper"],
        stat_labels={
            "mean": "ours: mean ± std",
            "t": "ours: mean [95% t CI]",
            "iqm": f"ours: IQM [95% bootstrap CI] (from {stats.MIN_BOOTSTRAP_SEEDS} seeds)",
            "best": "ours: best of seeds (the paper's statistic)",
            "paper": "paper: best of seeds",
        },
        bold_stat="mean",
        ci_stats=("t", "iqm"),
        notes=[
            "Final return: mean over the episodes of a run's last evaluation. std: sample std "
            "over seeds (ddof 1). t CI: Student-t interval of the mean over seeds (Avg: of the "
            "mean over tasks, Welch-Satterthwaite degrees of freedom); (n=k) in its place when a "
            f"cell has fewer than {MIN_CI_SEEDS} seeds."
            + (
                f" IQM and its stratified-bootstrap interval only for cells of at least "
                f"{stats.MIN_BOOTSTRAP_SEEDS} seeds (docs/metrics.md §9)."
                if with_iqm
                else f" No cell has the {stats.MIN_BOOTSTRAP_SEEDS} seeds an IQM needs: with "
                "fewer it trims nothing and a bootstrap cannot reach past the seeds' extremes."
            )
            + " Best of seeds is a maximum: it grows with the number of seeds."
        ],
    )


def _iqm_cell(
    method: str, column: str, per_task: list[np.ndarray], bootstrap_reps: int
) -> dict[str, Any]:
    """IQM [stratified-bootstrap CI] of a cell with at least `stats.MIN_BOOTSTRAP_SEEDS` seeds
    per task; a missing cell (the sub-row is dropped where none has them) below that."""
    fewest = min(v.size for v in per_task)
    if fewest < stats.MIN_BOOTSTRAP_SEEDS:
        return cell(method, "iqm", column, n=fewest, status="missing")
    low, high = stats.stratified_bootstrap_ci(per_task, stats.iqm, reps=bootstrap_reps)
    return cell(method, "iqm", column, stats.iqm(per_task), low=low, high=high, n=fewest)


def table1_imagined(
    selection: Selection,
    methods: Sequence[str],
    tasks: Sequence[str],
    reference: dict[str, pd.DataFrame] | None = None,
) -> TableData:
    """Table 1, lower half: imagined rewards over the final 10% of training (docs/metrics.md §2).

    Sub-rows: imagined reward on the episode scale (pooled over updates and seeds, mean ± std
    ddof 1), training-episode returns in the same window (secondary), the imagination fidelity
    gap ``G_final - mean(rho)`` (mean final return over seeds minus the imagined mean), the
    paper's numbers. Avg = mean over tasks of the means, as in the paper.
    """
    columns = _columns(tasks)
    cells: list[dict[str, Any]] = []
    for method in methods:
        means: dict[str, list[float]] = {"imagined": [], "training": [], "gap": []}
        for task in tasks:
            runs = selection.cell(method, task)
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
                cells.append(_avg_cell(method, stat, values))
    cells += _paper_cells((reference or {}).get("table1_imagined"), methods, columns, True)
    return TableData(
        name="table1_imagined",
        title="Imagined rewards over the final 10% of training, episode scale (mean ± std)",
        protocol=selection.protocol(methods),
        rows=list(methods),
        row_labels=_labels(methods),
        columns=columns,
        column_labels=_column_labels(columns),
        cells=cells,
        higher_is_better=dict.fromkeys(columns, True),
        decimals=dict.fromkeys(columns, 1),
        stats=["imagined", "training", "gap", "paper"],
        stat_labels={
            "imagined": "ours: imagined reward",
            "training": "ours: training returns",
            "gap": "ours: fidelity gap G - rho",
            "paper": "paper",
        },
        bold_stat="imagined",
        notes=[
            "Imagined reward rho: 1000/action repeat times the mean predicted reward of the "
            "updates in the final 10% of env frames, pooled over updates and seeds. Fidelity "
            "gap: mean final evaluation return over seeds minus mean rho (positive: the model "
            "imagines less reward than the policy earns)."
        ],
    )


def _lpv(record, key: str, source: str) -> tuple[float, str | None]:
    """(LPV, None) of one run's state space, or (NaN, why not) naming the run."""
    entry = (record.score["lpv"].get(source) or {}).get(key)
    if entry is None:
        return np.nan, None  # not recorded (e.g. no shared trajectories for this run)
    if entry["value"] is None:
        return np.nan, f"{record.name} {key} ({record.folder}): {entry['error']}"
    return float(entry["value"]), None


def table2_phase_volume(
    selection: Selection,
    tasks: Sequence[str],
    reference: dict[str, pd.DataFrame] | None = None,
) -> TableData:
    """Table 2: LPV of h^phys per task group, R2-Dreamer vs PH-Dreamer (docs/metrics.md §3).

    Columns: LPV of each model (mean over seeds, then over the group's requested tasks),
    Delta S (%), the difference in nats, and LPV of PH-Dreamer's projected x (ours only). A run
    whose LPV cannot be computed is left out of its cell and named in the caption.
    """
    baseline, method = control.REFERENCE_METHOD, PH_METHOD
    compared = [r for t in tasks for m in (baseline, method) for r in selection.cell(m, t)]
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
            for record in selection.cell(runs_of, task):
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
    paper = (reference or {}).get("table2_phase_volume")
    for group in groups:
        values = {}
        if paper is not None:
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
    names = _labels([baseline, method])
    notes = [
        "LPV: sum of the log standard deviations of the top principal components of h^phys "
        f"(burn-in {phase_volume.BURN_IN} steps); mean over seeds, then over the group's tasks. "
        "Delta S = 100 (LPV_R2 - LPV_PH) / |LPV_R2|."
    ]
    if source == "own":
        notes.append(
            "States along each run's own first final-evaluation episode: the shared probe "
            "trajectories (reproduce/phase_trajectories.py: the same observations through every "
            "model) need each run's checkpoint, which these runs' committed records do not keep. "
            "An own episode's volume also depends on the behaviour (a walker lying still has a "
            "small one), so these LPVs compare behaviours as much as latent spaces."
        )
    else:
        notes.append("States along the shared probe trajectories of the R2-Dreamer seed-0 policy.")
    partial = {g: m for g, m in groups.items() if m != phase_volume.TASK_GROUPS[g]}
    for group, members in partial.items():
        notes.append(
            f"{phase_volume.GROUP_LABELS[group]}: ours over {', '.join(members)} only; the "
            f"paper's over {', '.join(phase_volume.TASK_GROUPS[group])}."
        )
    if used and used != {phase_volume.COMPONENTS}:
        notes.append(
            f"Components used: {sorted(used)} (fewer than {phase_volume.COMPONENTS}: this "
            "budget's latent is smaller)."
        )
    if problems:
        notes.append("LPV not computable, run left out: " + "; ".join(problems) + ".")
    return TableData(
        name="table2_phase_volume",
        title="Log phase volume (lower is better) and its relative reduction",
        protocol=selection.protocol([baseline, method]),
        rows=list(groups),
        row_labels={
            g: phase_volume.GROUP_LABELS[g].split(" (")[0] + f" ({', '.join(partial[g])}, ours)"
            if g in partial
            else phase_volume.GROUP_LABELS[g]
            for g in groups
        },
        columns=["r2dreamer", "ph_dreamer", "delta_s", "nats", "ph_x"],
        column_labels={
            "r2dreamer": names[baseline],
            "ph_dreamer": names[method],
            "delta_s": "Delta S (%)",
            "nats": "Delta (nats)",
            "ph_x": f"{names[method]} LPV_x",
        },
        cells=cells,
        higher_is_better={"r2dreamer": False, "ph_dreamer": False},
        decimals={"r2dreamer": 3, "ph_dreamer": 3, "delta_s": 2, "nats": 3, "ph_x": 3},
        bold_axis="row",
        notes=notes,
    )


def run_energy(selection: Selection, methods: Sequence[str], tasks: Sequence[str]):
    """TEC and MSJ of each run's final evaluation (`control.final_energy`), one row per run."""
    pieces = [
        control.final_energy(r.eval)
        for r in selection.records
        if r.method in methods and r.task in tasks and len(r.eval)
    ]
    columns = ["method", "task", "seed", *control.METRICS]
    return pd.concat(pieces, ignore_index=True) if pieces else pd.DataFrame(columns=columns)


def _cells_without_runs(
    selection: Selection, methods: Sequence[str], tasks: Sequence[str]
) -> list[tuple[str, str]]:
    return [(m, t) for m in methods for t in tasks if not selection.cell(m, t)]


def _energy_cells(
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
        base = [_energy_seeds(energy, control.REFERENCE_METHOD, t, metric) for t in tasks]
        for method in methods:
            if method in scored.index and np.isfinite(scored.loc[method, "aggregate"]):
                n = int(seeds[method])
                low, high = np.nan, np.nan  # the normaliser itself is 100 by definition
                if method != control.REFERENCE_METHOD and n >= MIN_CI_SEEDS:
                    ours = [_energy_seeds(energy, method, t, metric) for t in tasks]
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
        cells.append(cell(method, "ours", _SEEDS, float(seeds[method]) if ran else np.nan))
        cells.append(cell(method, "paper", _SEEDS, status="n/r"))  # the paper: "several seeds"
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


def _energy_seeds(energy: pd.DataFrame, method: str, task: str, metric: str) -> np.ndarray:
    """(seeds,) values of `metric` of one method and task (`run_energy` rows)."""
    rows = (energy["method"] == method) & (energy["task"] == task)
    return energy.loc[rows, metric].to_numpy(dtype=np.float64)


_ENERGY_COLUMNS = ["tec", "tec_change", "msj", "msj_change"]
_SEEDS = "seeds"  # the fewest seeds of a task behind a row's Table 3 numbers
_ENERGY_LABELS = {
    "tec": "TEC",
    "tec_change": "TEC vs R2 (%)",
    "msj": "MSJ",
    "msj_change": "MSJ vs R2 (%)",
    "return": "Return (mean)",
    _SEEDS: "Seeds",
}


def _energy_note(tasks: Sequence[str]) -> str:
    several = len(tasks) > 1
    over = " per task, then averaged over tasks" if several else ""
    seeds = "Seeds column: the fewest of any task" if several else "Seeds column"
    return (
        "TEC (alpha = beta = 1) and MSJ of the final evaluation, mean over seeds per task, "
        f"normalised by R2-Dreamer's mean over its seeds (= 100){over}: a ratio of seed means "
        f"whatever the row's seed count (the {seeds}), not a mean of per-seed ratios; 'vs R2' = "
        "aggregate - 100; [95% CI]: delta-method t interval of the ratio of seed means "
        "(Welch-Satterthwaite degrees of freedom; docs/metrics.md §9), none for R2-Dreamer, the "
        "normaliser. The paper's rows are its six-task averages, with an unknown "
        "normaliser: compare the changes, not the absolute values; the paper's changes are "
        "derived from its reported numbers."
    )


def table3_energy(
    selection: Selection,
    methods: Sequence[str],
    tasks: Sequence[str],
    reference: dict[str, pd.DataFrame] | None = None,
) -> TableData:
    """Table 3: cross-task normalised TEC and MSJ, change vs R2-Dreamer (docs/metrics.md §4-§6)."""
    cells = _energy_cells(
        selection, methods, tasks, (reference or {}).get("table3_energy_smoothness")
    )
    return TableData(
        name="table3_energy",
        title="Control efficiency (TEC) and smoothness (MSJ), normalised by R2-Dreamer "
        "(lower is better)",
        protocol=selection.protocol(methods),
        rows=list(methods),
        row_labels=_labels(methods),
        columns=[*_ENERGY_COLUMNS, _SEEDS],
        column_labels={c: _ENERGY_LABELS[c] for c in [*_ENERGY_COLUMNS, _SEEDS]},
        cells=cells,
        higher_is_better={"tec": False, "msj": False},
        decimals={**dict.fromkeys(_ENERGY_COLUMNS, 2), _SEEDS: 0},
        missing=_cells_without_runs(selection, methods, tasks),
        ci_stats=("ours",),
        notes=[_energy_note(tasks)],
    )


def ablation_methods(methods: Sequence[str]) -> list[str]:
    """Rows of the ablation table: R2-Dreamer, then PH-Dreamer's variants (every method config
    built on ph_dreamer, in the experiment's order), then PH-Dreamer itself."""
    variants = [m for m in methods if m != PH_METHOD and catalog.is_variant_of(m, PH_METHOD)]
    rows = [control.REFERENCE_METHOD] if control.REFERENCE_METHOD in methods else []
    return rows + variants + ([PH_METHOD] if PH_METHOD in methods else [])


def ablations(
    selection: Selection,
    methods: Sequence[str],
    tasks: Sequence[str],
    reference: dict[str, pd.DataFrame] | None = None,
) -> TableData:
    """Ablations: Table 3's columns for PH-Dreamer's variants, plus the mean final return."""
    cells = _energy_cells(
        selection, methods, tasks, (reference or {}).get("table3_energy_smoothness")
    )
    finals = final_returns(selection, methods, tasks)
    for method in methods:
        per_task = [_seed_values(finals, method, task) for task in tasks]
        means = [float(v.mean()) if v.size else np.nan for v in per_task]
        n = min(v.size for v in per_task)
        average = _avg_cell(method, "ours", means, n=n) | {"column": "return"}
        if average["status"] == "ok" and n >= MIN_CI_SEEDS:
            average["low"], average["high"] = stats.tasks_mean_interval(per_task)
        cells.append(average)
        # The paper reports no returns for the ablations, and only best-of-seeds for the others.
        cells.append(cell(method, "paper", "return", status="n/r"))
    columns = [*_ENERGY_COLUMNS, "return", _SEEDS]
    return TableData(
        name="ablations",
        title="Ablations of PH-Dreamer: TEC and MSJ as in Table 3, and the mean final return",
        protocol=selection.protocol(methods),
        rows=list(methods),
        row_labels=_labels(methods),
        columns=columns,
        column_labels={c: _ENERGY_LABELS[c] for c in columns},
        cells=cells,
        higher_is_better={"tec": False, "msj": False, "return": True},
        decimals={**dict.fromkeys(_ENERGY_COLUMNS, 2), "return": 1, _SEEDS: 0},
        missing=_cells_without_runs(selection, methods, tasks),
        ci_stats=("ours",),
        notes=[
            _energy_note(tasks),
            "Return: mean over seeds of the final return"
            + (", averaged over tasks" if len(tasks) > 1 else "")
            + ", with its t 95% interval.",
        ],
    )


_ALIGNMENT_COLUMNS = ["r_current", "nrmse_current", "r_next", "nrmse_next"]
_ALIGNMENT_LABELS = {
    "r_current": "r (current)",
    "nrmse_current": "NRMSE (current)",
    "r_next": "r (post-action)",
    "nrmse_next": "NRMSE (post-action)",
}
_ALIGNMENT_NOTE = "Current: H_t against E_t; post-action: the prediction made at t against E_{t+1}."


def energy_alignment(
    selection: Selection, methods: Sequence[str], tasks: Sequence[str]
) -> TableData:
    """Figure 3's numbers per method (docs/metrics.md §7): Pearson r and NRMSE of the current-state
    and post-action energy predictions against MuJoCo's energy along each run's final
    evaluation episode; mean ± std over seeds (pooled over tasks). Rows: the methods with an
    energy model. The paper reports no numbers (its Figure 3 is qualitative)."""
    rows = [m for m in methods if any(r.score.get("alignment") for r in selection.of([m]))]
    cells: list[dict[str, Any]] = []
    for method in rows:
        runs = [r for r in selection.of([method]) if r.task in tasks and r.score.get("alignment")]
        for column in _ALIGNMENT_COLUMNS:
            values = np.array(
                [
                    r.score["alignment"][column]
                    for r in runs
                    if r.score["alignment"][column] is not None
                ],
                dtype=np.float64,
            )
            spread = float(values.std(ddof=1)) if values.size > 1 else np.nan
            mean = float(values.mean()) if values.size else np.nan
            cells.append(cell(method, "ours", column, mean, std=spread, n=int(values.size)))
            cells.append(cell(method, "paper", column, status="n/r"))
    return TableData(
        name="energy_alignment",
        title="Energy alignment of the final evaluation episode: Pearson r (higher is better) "
        "and NRMSE (lower is better) of the predicted against MuJoCo's energy",
        protocol=selection.protocol(rows),
        rows=rows,
        row_labels=_labels(rows),
        columns=list(_ALIGNMENT_COLUMNS),
        column_labels=dict(_ALIGNMENT_LABELS),
        cells=cells,
        higher_is_better={"r_current": True, "r_next": True},
        decimals=dict.fromkeys(_ALIGNMENT_COLUMNS, 3),
        stat_labels={"ours": "ours: mean ± std over seeds", "paper": "paper"},
        notes=[
            _ALIGNMENT_NOTE + " NRMSE = RMSE / std(E). Steps without a full q-history are left out."
        ],
    )


_DIFFERENCE_COLUMNS = ["return", "tec_work", "tec_heat", "msj"]
MSJ_UNIT = 1e6  # tables print MSJ in millions (walker's is 1e7-1e9)
MSJ_LABEL = "MSJ (1e6)"


def _run_quantities(selection: Selection, method: str, task: str) -> dict[str, np.ndarray]:
    """Per run of one cell: final return, and TEC work, TEC heat, MSJ of its final evaluation
    (mean over episodes), as arrays over seeds."""
    runs = selection.cell(method, task)
    out: dict[str, list[float]] = {c: [] for c in _DIFFERENCE_COLUMNS}
    for record in runs:
        rows = record.eval[record.eval["env_frames"] == record.eval["env_frames"].max()]
        out["return"].append(float(rows["return"].mean()))
        for column in ("tec_work", "tec_heat", "msj"):
            out[column].append(float(rows[column].mean()))
    return {c: np.asarray(v, dtype=np.float64) for c, v in out.items()}


def differences(
    selection: Selection,
    methods: Sequence[str],
    tasks: Sequence[str],
    bootstrap_reps: int = stats.BOOTSTRAP_REPS,
) -> TableData:
    """Each method against R2-Dreamer: the difference in final return, TEC work, TEC heat and
    MSJ (mean over seeds, then over tasks), with its Welch t 95% interval over seeds and, where
    both sides have at least `stats.MIN_BOOTSTRAP_SEEDS` seeds, a percentile bootstrap interval
    (`stats.bootstrap_difference_ci`; the sub-row is left out when no cell has one); below
    `MIN_CI_SEEDS` seeds on either side the seed count instead."""
    base = control.REFERENCE_METHOD
    rows = [m for m in methods if m != base]
    cells: list[dict[str, Any]] = []
    reference = {t: _run_quantities(selection, base, t) for t in tasks}
    for method in rows:
        quantities = {t: _run_quantities(selection, method, t) for t in tasks}
        for column in _DIFFERENCE_COLUMNS:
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
                low, high = stats.bootstrap_difference_ci(ours, theirs, bootstrap_reps)
                cells.append(cell(method, "bootstrap", column, point, low=low, high=high, n=n))
            else:
                cells.append(cell(method, "bootstrap", column, n=n, status="missing"))
    base_name = catalog.display_name(base)
    bootstrapped = any(c["stat"] == "bootstrap" and c["status"] == "ok" for c in cells)
    if not bootstrapped:
        cells = [c for c in cells if c["stat"] != "bootstrap"]
    return TableData(
        name="differences",
        title=f"Difference to {base_name}: final return (higher is better), TEC work, TEC heat "
        "and MSJ (lower is better), with 95% intervals over seeds",
        protocol=selection.protocol([base, *rows]),
        rows=rows,
        row_labels=_labels(rows),
        columns=list(_DIFFERENCE_COLUMNS),
        column_labels={
            "return": "Return",
            "tec_work": "TEC work",
            "tec_heat": "TEC heat",
            "msj": MSJ_LABEL,
        },
        cells=cells,
        higher_is_better={},
        decimals=dict.fromkeys(_DIFFERENCE_COLUMNS, 1),
        stats=["welch", *(["bootstrap"] if bootstrapped else [])],
        stat_labels={
            "welch": f"minus {base_name} [Welch t CI]",
            "bootstrap": f"minus {base_name} [bootstrap CI] (from {stats.MIN_BOOTSTRAP_SEEDS} "
            "seeds)",
        },
        # Nothing is bold (no direction is given); the bold stat names whose cells count as
        # missing in the footnote.
        bold_stat="welch",
        ci_stats=("welch", "bootstrap"),
        notes=[
            "Per run: the final evaluation's mean over episodes; per method and task: the mean "
            "over seeds; difference = method - R2-Dreamer, averaged over tasks. Welch t CI: "
            "the groups' sample variances, Welch-Satterthwaite degrees of freedom. "
            + (
                "Bootstrap CI (cells of at least "
                f"{stats.MIN_BOOTSTRAP_SEEDS} seeds a side): percentile, seeds of each method and "
                "task resampled independently. "
                if bootstrapped
                else f"No bootstrap interval: no cell has {stats.MIN_BOOTSTRAP_SEEDS} seeds a "
                "side, and with fewer a percentile bootstrap cannot reach past the seeds' "
                "extremes. "
            )
            + "Each row is one of several comparisons: an interval excluding 0 is not corrected "
            "for multiplicity. The paper reports no such differences."
        ],
    )


def _baseline_difference(
    method: str, policy: str, column: str, ours: list[np.ndarray], theirs: list[np.ndarray]
) -> dict[str, Any]:
    """One `versus_baselines` cell: mean over the column's tasks of (seed mean - policy mean),
    with the Welch t interval where both sides have a spread and there are `MIN_CI_SEEDS` seeds."""
    if not all(a.size for a in ours):
        return cell(method, policy, column)  # a task without a run
    if not all(b.size for b in theirs):
        return cell(method, policy, column, status="n/b")
    if not all(np.isfinite(x).all() for x in ours + theirs):
        return cell(method, policy, column, status="nan")
    n = min(a.size for a in ours)
    low, high = (
        stats.welch_difference_ci(ours, theirs)
        if n >= MIN_CI_SEEDS and min(b.size for b in theirs) >= 2
        else (np.nan, np.nan)
    )
    point = stats.mean_difference(ours, theirs)
    return cell(method, policy, column, point, low=low, high=high, n=n)


def versus_baselines(
    selection: Selection,
    methods: Sequence[str],
    tasks: Sequence[str],
    baseline_returns: pd.DataFrame,
) -> TableData:
    """Each method's final return against the two policies that learn nothing on the same task
    (`phbench.results.baselines`): mean ± std over seeds, and per policy the mean over seeds
    minus the policy's mean over its episodes with a 95% Welch t interval, seeds against
    episodes (`stats.welch_difference_ci`; Avg: the mean difference over tasks). A method beats
    a baseline by its interval when the interval's low end is above 0. Below `MIN_CI_SEEDS`
    seeds the seed count instead of the interval, and no interval against a single baseline
    episode (no spread); ``n/b`` where a task has no episodes of the policy."""
    finals = final_returns(selection, methods, tasks)
    summary = returns.across_seeds(finals).set_index(["method", "task"])
    columns = _columns(tasks)
    policy_returns = {
        p: {t: baselines.returns_of(baseline_returns, t, p) for t in tasks}
        for p in baselines.POLICIES
    }
    # Each column's tasks: a task's own, and all of them for the average.
    column_tasks = {t: [t] for t in tasks} | ({"avg": list(tasks)} if "avg" in columns else {})
    cells: list[dict[str, Any]] = []
    for method in methods:
        ours = {t: _seed_values(finals, method, t) for t in tasks}
        cells += _mean_cells(summary, method, tasks, columns)
        for policy, theirs in policy_returns.items():
            cells += [
                _baseline_difference(
                    method, policy, column, [ours[t] for t in used], [theirs[t] for t in used]
                )
                for column, used in column_tasks.items()
            ]
    notes = [
        "Final return: mean over the episodes of a run's last evaluation; mean ± std over seeds "
        "(ddof 1). Minus a baseline: the mean over seeds minus the baseline policy's mean over "
        "its episodes on the same task (results/baselines/, reproduce/baseline_policies.py), "
        "with a 95% Welch t interval of seeds against episodes (the seeds' spread holds the "
        f"evaluation episodes' too); (n=k) in its place below {MIN_CI_SEEDS} seeds. A method "
        "beats a baseline by its interval where the interval lies above 0."
    ]
    single = [
        f"{text} on {catalog.task_label(t)}"
        for p, text in baselines.POLICIES.items()
        for t in tasks
        if policy_returns[p][t].size == 1
    ]
    if single:
        notes.append(f"No interval against a single baseline episode: {', '.join(single)}.")
    notes += [n for task in tasks if (n := _baselines_note(baseline_returns, task))]
    return TableData(
        name="versus_baselines",
        title="Final return against the random and zero-action policies on the same task "
        "(higher is better)",
        protocol=selection.protocol(methods),
        rows=list(methods),
        row_labels=_labels(methods),
        columns=columns,
        column_labels=_column_labels(columns),
        cells=cells,
        higher_is_better={},  # differences to fixed policies: no row is the best
        decimals=dict.fromkeys(columns, 1),
        stats=["mean", *baselines.POLICIES],
        stat_labels={
            "mean": "final return: mean ± std",
            **{p: f"minus {text} [Welch t CI]" for p, text in baselines.POLICIES.items()},
        },
        # Nothing is bold; a run-less cell of the bold stat is named in the footnote.
        bold_stat="mean",
        ci_stats=tuple(baselines.POLICIES),
        notes=notes,
    )


def study_summary(
    selection: Selection,
    methods: Sequence[str],
    tasks: Sequence[str],
    baseline_returns: pd.DataFrame,
) -> TableData:
    """One row per method, what a study's reader needs first: the final return with its t
    interval, its difference to the random-action policy (Welch t), and TEC and MSJ normalised by
    R2-Dreamer (delta-method intervals), each averaged over the tasks where there are several
    (docs/metrics.md §9); the full tables hold the rest."""
    finals = final_returns(selection, methods, tasks)
    random = [baselines.returns_of(baseline_returns, t, "random") for t in tasks]
    energy = {
        (c["row"], c["column"]): c
        for c in _energy_cells(selection, methods, tasks, None)
        if c["stat"] == "ours" and c["column"] in ("tec", "msj")
    }
    cells: list[dict[str, Any]] = []
    for method in methods:
        per_task = [_seed_values(finals, method, t) for t in tasks]
        n = min(v.size for v in per_task)
        if n == 0:
            cells.append(cell(method, "ours", "return"))
        else:
            low, high = stats.tasks_mean_interval(per_task) if n >= MIN_CI_SEEDS else (np.nan,) * 2
            cells.append(
                cell(method, "ours", "return", stats.mean(per_task), low=low, high=high, n=n)
            )
        versus = _baseline_difference(method, "random", "vs_random", per_task, random)
        cells.append(versus | {"stat": "ours"})
        for column in ("tec", "msj"):
            cells.append(energy.get((method, column), cell(method, "ours", column)))
    several = len(tasks) > 1
    return TableData(
        name="summary",
        title="Each method in one row: final return, its difference to random actions, and TEC "
        "and MSJ normalised by R2-Dreamer (= 100)" + (", averaged over tasks" if several else ""),
        protocol=selection.protocol(methods),
        rows=list(methods),
        row_labels=_labels(methods),
        columns=["return", "vs_random", "tec", "msj"],
        column_labels={
            "return": "Return [95% t CI]",
            "vs_random": "minus random [95% Welch t CI]",
            "tec": "TEC [95% CI]",
            "msj": "MSJ [95% CI]",
        },
        cells=cells,
        higher_is_better={},
        decimals={"return": 1, "vs_random": 1, "tec": 1, "msj": 1},
        stats=["ours"],
        stat_labels={"ours": "ours"},
        ci_stats=("ours",),
        missing=_cells_without_runs(selection, methods, tasks),
        notes=[
            "Return: the final evaluation's mean over episodes, mean over seeds with its Student-t "
            "interval. Minus random: the mean over seeds minus the random-action policy's mean "
            "over its episodes, Welch t interval of seeds against episodes. TEC and MSJ: 100 x the "
            "method's seed mean over R2-Dreamer's, delta-method t interval on the log ratio "
            "(none for R2-Dreamer, the normaliser). Intervals are not corrected for the number "
            "of rows compared. Full tables: table1_returns, versus_baselines, table3_energy, "
            "differences, runs."
        ],
    )


@dataclass(frozen=True)
class _RunColumn:
    label: str
    decimals: int


_RUN_COLUMNS = {
    "previous": _RunColumn("Previous return", 1),
    "final": _RunColumn("Final return", 1),
    "tec_work": _RunColumn("TEC work", 1),
    "tec_heat": _RunColumn("TEC heat", 1),
    "msj": _RunColumn(MSJ_LABEL, 1),
    "r_current": _RunColumn(_ALIGNMENT_LABELS["r_current"], 2),
    "r_next": _RunColumn(_ALIGNMENT_LABELS["r_next"], 2),
}


def _run_stat(task: str, seed: int) -> str:
    """The runs table's sub-row id of one run."""
    return f"{task}/seed{seed}"


def _evaluation_frames(record) -> list[int]:
    """The env frames of a run's evaluations, in order."""
    return sorted(int(f) for f in record.eval["env_frames"].unique())


def _number_cell(row: str, stat: str, column: str, value: float | None, **extra):
    """A run's quantity: ``n/a`` if the run has none (None), ``nan`` if it is not finite."""
    if value is None:
        return cell(row, stat, column, status="n/a")
    value = float(value)
    return cell(row, stat, column, value, status=None if np.isfinite(value) else "nan", **extra)


def _run_cells(record, stat: str) -> list[dict[str, Any]]:
    """One run's cells in `runs`: its last two evaluations (mean ± sample std over episodes),
    the final evaluation's TEC work, heat and MSJ (means over episodes), and its energy r where
    it has an energy model."""
    frame, frames, row = record.eval, _evaluation_frames(record), record.method

    def returns_at(column: str, frames_at: int | None) -> dict[str, Any]:
        if frames_at is None:
            return _number_cell(row, stat, column, None)
        values = frame.loc[frame["env_frames"] == frames_at, "return"].to_numpy(float)
        spread = float(values.std(ddof=1)) if values.size > 1 else np.nan
        return _number_cell(row, stat, column, values.mean(), std=spread, n=int(values.size))

    last = frame[frame["env_frames"] == frames[-1]]
    out = [
        returns_at("previous", frames[-2] if len(frames) > 1 else None),
        returns_at("final", frames[-1]),
        _number_cell(row, stat, "tec_work", last["tec_work"].mean()),
        _number_cell(row, stat, "tec_heat", last["tec_heat"].mean()),
        _number_cell(row, stat, "msj", last["msj"].mean() / MSJ_UNIT),
    ]
    fit = record.score.get("alignment")  # None: no energy model
    for column in ("r_current", "r_next"):
        if fit is None:
            out.append(_number_cell(row, stat, column, None))
        else:  # an r stored as null was NaN (a constant series)
            value = fit.get(column)
            out.append(_number_cell(row, stat, column, np.nan if value is None else value))
    return out


def _untrained_note(missing: dict[str, dict[str, list[int]]]) -> str | None:
    """ "No complete run: DreamerV3: Walker-S seeds 1, 2." from method -> task -> seeds."""

    def seeds_text(task: str, seeds: list[int]) -> str:
        word = "seed" if len(seeds) == 1 else "seeds"
        return f"{catalog.task_label(task)} {word} {', '.join(map(str, seeds))}"

    parts = [
        f"{catalog.display_name(method)}: "
        + "; ".join(seeds_text(task, seeds) for task, seeds in per_task.items())
        for method, per_task in missing.items()
    ]
    return f"No complete run: {'; '.join(parts)}." if parts else None


def _baselines_note(baseline_returns: pd.DataFrame, task: str) -> str | None:
    """The random and zero-action policies' returns on a task, as a caption sentence."""
    parts = []
    for policy, text in baselines.POLICIES.items():
        values = baselines.returns_of(baseline_returns, task, policy)
        if values.size:
            spread = f" ± {values.std(ddof=1):.1f}" if values.size > 1 else ""
            episodes = f"{values.size} episode{'s' if values.size > 1 else ''}"
            parts.append(f"{text} {values.mean():.1f}{spread} ({episodes})")
    return f"Baselines on {catalog.task_label(task)}: {', '.join(parts)}." if parts else None


def _grid_runs(selection: Selection, methods, tasks, seeds):
    """(method, task, seed, sub-row id, its complete record or None) of every run of the grid,
    in the per-run tables' order."""
    for method in methods:
        done = {(r.task, r.seed): r for r in selection.of([method]) if r.task in tasks}
        for task in tasks:
            for seed in seeds:
                yield method, task, seed, _run_stat(task, seed), done.get((task, seed))


def _per_run_table(
    name: str,
    title: str,
    selection: Selection,
    methods: Sequence[str],
    tasks: Sequence[str],
    seeds: Sequence[int],
    columns: dict[str, _RunColumn],
    cells: list[dict[str, Any]],
    notes: list[str],
) -> TableData:
    """A table with one sub-row per (task, seed) of each method (`runs`, `diagnostics`).

    No sub-row is the bold one, so no cell is bold and `missing` stays empty: a caption names
    the untrained runs by seed instead of one entry per cell."""
    return TableData(
        name=name,
        title=title,
        protocol=selection.protocol(methods),
        rows=list(methods),
        row_labels=_labels(methods),
        columns=list(columns),
        column_labels={c: spec.label for c, spec in columns.items()},
        cells=cells,
        higher_is_better={},  # single runs: nothing is bold
        decimals={c: spec.decimals for c, spec in columns.items()},
        stats=[_run_stat(task, seed) for task in tasks for seed in seeds],
        stat_labels={
            _run_stat(t, s): f"{catalog.task_label(t)} seed {s}" for t in tasks for s in seeds
        },
        bold_stat="",
        notes=notes,
    )


def runs(
    selection: Selection,
    methods: Sequence[str],
    tasks: Sequence[str],
    seeds: Sequence[int],
    baseline_returns: pd.DataFrame,
) -> TableData:
    """Every run of the grid on its own, one sub-row per (task, seed): the numbers that the
    other tables aggregate over seeds, so a reader sees which seed moves a mean. The caption
    gives the random and zero-action policies' returns on the same tasks and names the runs
    without a complete record."""
    cells: list[dict[str, Any]] = []
    missing: dict[str, dict[str, list[int]]] = {}  # method -> task -> seeds without a run
    previous: set[int] = set()  # frames of the evaluations before the last
    for method, task, seed, stat, record in _grid_runs(selection, methods, tasks, seeds):
        if record is not None:
            cells += _run_cells(record, stat)
            previous.update(_evaluation_frames(record)[-2:-1])
        else:
            cells += [cell(method, stat, column) for column in _RUN_COLUMNS]
            missing.setdefault(method, {}).setdefault(task, []).append(seed)
    notes = [
        "Previous / final: the return of the run's last evaluation but one "
        f"({' / '.join(f'{f:,}' for f in sorted(previous)) or 'none'} env frames) and of its "
        "last, mean ± sample std over its episodes; TEC work, TEC heat and MSJ (in millions): "
        "the final evaluation's means over episodes; r: Pearson r of the predicted against "
        "MuJoCo's energy along the first final-evaluation episode. " + _ALIGNMENT_NOTE
    ]
    notes += [n for task in tasks if (n := _baselines_note(baseline_returns, task))]
    if untrained := _untrained_note(missing):
        notes.append(untrained)
    title = (
        "Every run: return at its last two evaluations, TEC work, TEC heat and MSJ of its final "
        "evaluation, and energy alignment"
    )
    return _per_run_table(
        "runs", title, selection, methods, tasks, seeds, _RUN_COLUMNS, cells, notes
    )


_DIAGNOSTIC_COLUMNS = {
    "final": _RunColumn("Final return", 1),
    "policy_mean": _RunColumn("Policy mean, fixed starts", 1),
    "policy_samples": _RunColumn("Policy samples, fixed starts", 1),
    "spread_ratio": _RunColumn("Action effect: model / MuJoCo spread", 2),
    "rank_rho": _RunColumn("Action effect: rank rho", 2),
    "kl_below_free": _RunColumn("Raw KL < free bits (% of updates)", 0),
}


def _collapse_cell(record, stat: str) -> dict[str, Any]:
    """The share of a run's logged updates whose raw KL is below the free bits
    (`metrics.collapse`), from its committed train.csv.gz; ``n/l`` where it lacks the column."""
    from phbench.metrics import collapse

    path = Path(record.folder) / scores.TRAIN_TRACE_FILE
    train = pd.read_csv(path, usecols=lambda c: c == collapse.RAW_KL) if path.exists() else None
    kl_free = float((record.score.get("config") or {}).get("kl_free", 1.0))
    fraction = None if train is None else collapse.below_free_bits(train, kl_free)
    if fraction is None:
        return cell(record.method, stat, "kl_below_free", status="n/l")
    return _number_cell(record.method, stat, "kl_below_free", 100 * fraction)


def _diagnostic_cells(record, stat: str) -> list[dict[str, Any]]:
    """One run's cells in `diagnostics`: its final evaluation (as in `runs`) beside what
    `phbench.diagnostics` measured from its final checkpoint; ``n/m`` where nothing was."""
    row, found = record.method, record.diagnostics
    out = [next(c for c in _run_cells(record, stat) if c["column"] == "final")]
    out.append(_collapse_cell(record, stat))
    if found is None:
        return out + [
            cell(row, stat, column, status="n/m") for column in list(_DIAGNOSTIC_COLUMNS)[1:-1]
        ]
    for column, key in (
        ("policy_mean", "policy_mean_returns"),
        ("policy_samples", "policy_sample_returns"),
    ):
        values = np.asarray(found[key], dtype=float)
        out.append(
            _number_cell(row, stat, column, values.mean(), std=values.std(ddof=1), n=values.size)
        )
    effects = found["action_effects"]
    for column in ("spread_ratio", "rank_rho"):
        value = effects.get(column)  # stored as null where undefined (a constant series)
        out.append(_number_cell(row, stat, column, np.nan if value is None else value))
    return out


def diagnostics(
    selection: Selection, methods: Sequence[str], tasks: Sequence[str], seeds: Sequence[int]
) -> TableData:
    """Every run's final return beside its diagnostics (`phbench.diagnostics`): its final
    policy over more episodes, from starts shared by every run, acting with its mean and with its
    samples, and whether its world model knows what actions do. One sub-row per (task, seed), as
    in `runs`; the caption counts the runs measured."""
    cells: list[dict[str, Any]] = []
    scored = measured = 0
    episodes: set[int] = set()
    setups: set[tuple[int, int]] = set()  # (start states, horizon) of the action probe
    finals: set[int] = set()  # episodes of the runs' final evaluations
    for method, _, _, stat, record in _grid_runs(selection, methods, tasks, seeds):
        if record is None:
            cells += [cell(method, stat, column) for column in _DIAGNOSTIC_COLUMNS]
            continue
        cells += (run_cells := _diagnostic_cells(record, stat))
        finals.add(run_cells[0]["n"])
        scored += 1
        if (found := record.diagnostics) is not None:
            measured += 1
            episodes.add(int(found["episodes"]))
            setup = found["action_effects_setup"]
            setups.add((len(setup["starts"]), int(setup["horizon"])))
    count = " / ".join(str(e) for e in sorted(episodes)) or "n"
    finals_text = " / ".join(str(e) for e in sorted(finals)) or "its"
    starts = " / ".join(str(n) for n, _ in sorted(setups)) or "a few"
    horizons = " / ".join(f"{h}-step" for _, h in sorted(setups)) or "H-step"
    notes = [
        f"Measured from the final checkpoint of {measured} of the {scored} complete runs (a run "
        "is measured on the machine that trained it, by reproduce/diagnose.py, which "
        "reproduce/study.py runs as each run completes; the others show n/m). Final return: "
        f"the protocol's last evaluation ({finals_text} episodes), mean ± sample std. Policy "
        f"mean / samples: {count} episodes acting with the policy's mean (as evaluations do) "
        "and with its samples (as training episodes do), from the same initial states in every "
        f"run; mean ± sample std. Action effect: constant actions tried from {starts} states "
        f"of one episode, the model's spread of {horizons} reward sums over actions divided by "
        "MuJoCo's, and their rank correlation (1: the model orders the actions as MuJoCo does)."
    ]
    title = (
        "Every run's final return beside its final policy on more, shared starts and its world "
        "model's action effects"
    )
    return _per_run_table(
        "diagnostics", title, selection, methods, tasks, seeds, _DIAGNOSTIC_COLUMNS, cells, notes
    )


_COMPUTE_LABELS = {"runs": "Runs", "hours": "Training h per run", "total": "Training h in all"}
_COMPUTE_DECIMALS = {"runs": 0, "hours": 2, "total": 1}
UNKNOWN_MACHINE = "machine unknown or mixed"
ALL_METHODS_ROW = "all"


def compute(selection: Selection, methods: Sequence[str], tasks: Sequence[str]) -> TableData:
    """What the complete runs took to train (docs/metrics.md §13), per method and per machine
    (one sub-row each): the run count, the training hours per run (mean ± sample std) and in
    all, and a last row over every method. The machine is the one every start of a run names in
    its manifest (`manifest.trained_on`); the hours are summary.json's ``wall_s``, which
    score.json copies (runs without one are left out and counted in the caption)."""
    chosen = [r for r in selection.of(methods) if r.task in tasks]
    timed = [r for r in chosen if r.score.get("wall_s") is not None]
    machine_by_run = {r.name: manifest.trained_on(r.folder) or UNKNOWN_MACHINE for r in timed}
    machines = sorted(set(machine_by_run.values()), key=lambda m: (m == UNKNOWN_MACHINE, m))
    methods_timed = [m for m in methods if any(r.method == m for r in timed)]
    rows = [*methods_timed, ALL_METHODS_ROW] if methods_timed else []
    cells = [
        c
        for row in rows
        for machine in machines
        for c in _compute_cells(
            row,
            machine,
            [
                float(r.score["wall_s"]) / 3600
                for r in timed
                if row in (ALL_METHODS_ROW, r.method) and machine_by_run[r.name] == machine
            ],
        )
    ]
    untimed = len(chosen) - len(timed)
    notes = [
        "Training h: the run's recorded training time (summary.json wall_s: the environment "
        "steps, updates, evaluations and checkpoint saves of every start, summed; not a start's "
        "set-up, nor frames trained again after a stop, since a resume continues from the "
        "checkpoint's count). Machine: the one every start of the run names in its "
        f"manifest.json ('{UNKNOWN_MACHINE}': no manifest, a manifest that does not name the "
        "processor, or starts on different machines; a manifest older than its per-start "
        "records names only its last start's). " + _threads_note(timed) + " A run that shared "
        "the cores with other runs took longer than one alone would."
    ]
    if untimed:
        notes.append(f"{untimed} complete run(s) without a recorded training time are left out.")
    return TableData(
        name="compute",
        title="Training time of the complete runs, per method and per machine that trained them",
        protocol=selection.protocol(methods),
        rows=rows,
        row_labels=_labels(methods_timed) | {ALL_METHODS_ROW: "All methods"},
        columns=list(_COMPUTE_LABELS),
        column_labels=dict(_COMPUTE_LABELS),
        cells=cells,
        higher_is_better={},
        decimals=dict(_COMPUTE_DECIMALS),
        stats=machines,
        stat_labels={m: m for m in machines},
        bold_stat="",
        notes=notes,
        sparse=True,
    )


def _compute_cells(row: str, machine: str, hours: list[float]) -> list[dict[str, Any]]:
    """The `compute` cells of one method (or all) on one machine from its runs' hours; none
    where no run of it trained there (the table is sparse: that sub-row is left out)."""
    if not hours:
        return []
    values, n = np.asarray(hours), len(hours)
    spread = float(values.std(ddof=1)) if n > 1 else np.nan
    return [
        cell(row, machine, "runs", float(n), n=n),
        cell(row, machine, "hours", float(values.mean()), std=spread, n=n),
        cell(row, machine, "total", float(values.sum()), n=n),
    ]


def _threads_note(runs: Sequence) -> str:
    """How many runs used each torch thread count (their manifest config's, as their last start
    set it): counts in order, then torch's default (null: every core), then unrecorded."""
    counts = Counter(_torch_threads(r.folder) for r in runs)

    def order(threads: int | None | str) -> tuple[int, int]:
        return (0, threads) if isinstance(threads, int) else (1 if threads is None else 2, 0)

    def label(threads: int | None | str) -> str:
        return {None: "torch default", "?": "not recorded"}.get(threads, str(threads))

    parts = [
        f"{label(t)} ({counts[t]} run{'' if counts[t] == 1 else 's'})"
        for t in sorted(counts, key=order)
    ]
    return f"Torch threads per run: {', '.join(parts)}." if parts else ""


def _torch_threads(folder: Path) -> int | None | str:
    """`torch_threads` of a score folder's manifest config: an int, None (torch's default), or
    "?" where the manifest or the key is missing."""
    try:
        config = manifest.recorded_config(folder)
    except records.RecordError:
        config = None
    if config is None or "torch_threads" not in config:
        return "?"
    return config["torch_threads"]
