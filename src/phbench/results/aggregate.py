"""From run records to score files and to the data of each table.

Only complete runs (summary.json present) of the requested budget enter a table; every
(method, task) cell without one is reported as missing, never filled or silently averaged.

A table's data is a `TableData`: ordered rows (methods or task groups), columns (tasks or
quantities), and, per row, one or more *stats* shown as sub-rows (e.g. "best of seeds",
"mean ± std", "paper"). Its `cells` DataFrame has one row per (row, stat, column) with
``value, std, low, high, n, status``; status is

- ``ok``: a number;
- ``missing``: no complete run for the cell (rendered ``--``);
- ``incomplete``: an aggregate (Avg, Table 3) over cells of which one is missing (``missing``);
- ``n/r``: the paper reports no number here.
"""

from __future__ import annotations

import gzip
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from phbench.metrics import control, imagination, phase_volume, returns, stats
from phbench.results import records
from phbench.results.records import EVAL_COLUMNS, RecordError, RunRecord

PAPER_TASKS: tuple[str, ...] = (
    "cheetah_run",
    "walker_stand",
    "reacher_easy",
    "hopper_hop",
    "walker_walk",
    "walker_run",
)
TASK_LABELS = {
    "cheetah_run": "Cheetah-Run",
    "walker_stand": "Walker-S",
    "reacher_easy": "Reacher-E",
    "hopper_hop": "Hopper-Hop",
    "walker_walk": "Walker-W",
    "walker_run": "Walker-R",
    "avg": "Avg",
}
# Used only when a run's config lacks method.display_name (configs/method/<id>.yaml is the source).
DISPLAY_NAMES = {
    "dreamerv3": "DreamerV3",
    "dreamer_infonce": "Dreamer-InfoNCE",
    "hrssm": "HRSSM",
    "dreamer_pro": "DreamerPro",
    "r2dreamer": "R2-Dreamer",
    "ph_dreamer": "PH-Dreamer",
    "ph_dreamer_wo_implicit": "PH-Dreamer w/o Implicit",
    "ph_dreamer_wo_explicit": "PH-Dreamer w/o Explicit",
}
TABLE1_METHODS = ("dreamerv3", "dreamer_infonce", "hrssm", "dreamer_pro", "r2dreamer", "ph_dreamer")
TABLE3_METHODS = (
    "hrssm",
    "dreamerv3",
    "dreamer_pro",
    "r2dreamer",
    "ph_dreamer_wo_implicit",
    "ph_dreamer_wo_explicit",
    "ph_dreamer",
)
ABLATION_METHODS = ("r2dreamer", "ph_dreamer_wo_implicit", "ph_dreamer_wo_explicit", "ph_dreamer")
PAPER_BUDGET = "paper"
PAPER_ENV_FRAMES = 500_000
DEFAULT_ACTION_REPEAT = 2  # contract: one agent step = 2 env frames on DMC
CELL_COLUMNS = ["row", "stat", "column", "value", "std", "low", "high", "n", "status"]

REFERENCE_FILES = {
    "table1_returns": "table1_returns.csv",
    "table1_imagined": "table1_imagined.csv",
    "table2_phase_volume": "table2_phase_volume.csv",
    "table3_energy_smoothness": "table3_energy_smoothness.csv",
}


# -- collecting runs ----------------------------------------------------------------------------


def run_budget(record: RunRecord) -> str:
    """Budget name of a run: summary, else manifest, else config ``budget.name``; "unknown"."""
    for source in (record.summary, record.manifest):
        if source and source.get("budget"):
            return str(source["budget"])
    budget = record.config.get("budget")
    if isinstance(budget, dict) and budget.get("name"):
        return str(budget["name"])
    return "unknown"


def run_identity(record: RunRecord) -> tuple[str, str, int]:
    """(method, task, seed) of a run, from its eval rows or else its summary."""
    if len(record.eval):
        first = record.eval.iloc[0]
        return str(first["method"]), str(first["task"]), int(first["seed"])
    if record.summary:
        return (
            str(record.summary["method"]),
            str(record.summary["task"]),
            int(record.summary["seed"]),
        )
    raise RecordError(record.path, "empty eval.csv and no summary: cannot tell which run it is")


def display_name(method: str, runs: Iterable[RunRecord] = ()) -> str:
    """Display name of a method id: from a run config's method.display_name, else built in."""
    for record in runs:
        node = record.config.get("method")
        if (
            isinstance(node, dict)
            and node.get("display_name")
            and run_identity(record)[0] == method
        ):
            return str(node["display_name"])
    return DISPLAY_NAMES.get(method, method)


def load_runs(runs_root: Path | str, experiment: str) -> list[RunRecord]:
    """Every run below ``<runs_root>/<experiment>`` (complete or not), sorted by folder."""
    return [records.read_run(path) for path in records.find_runs(Path(runs_root) / experiment)]


def select_budget(runs: Sequence[RunRecord], budget: str | None) -> tuple[list[RunRecord], str]:
    """Runs of one budget. With `budget` None, all runs must share one budget.

    Raises:
        ValueError: If `budget` is None and several budgets are present.
    """
    found = sorted({run_budget(run) for run in runs})
    if budget is None:
        if len(found) > 1:
            raise ValueError(f"runs of several budgets {found}: pass one budget")
        budget = found[0] if found else "unknown"
    return [run for run in runs if run_budget(run) == budget], budget


def collect_scores(runs_root: Path | str, experiment: str) -> pd.DataFrame:
    """All eval rows of an experiment's runs, long format.

    Returns:
        The eval.csv columns plus ``budget`` and ``complete``, one row per (method, task, seed,
        env_frames, episode), sorted.
    """
    frames = []
    for record in load_runs(runs_root, experiment):
        frame = record.eval.copy()
        frame["budget"] = run_budget(record)
        frame["complete"] = record.complete
        frames.append(frame)
    columns = [*EVAL_COLUMNS, "budget", "complete"]
    if not frames:
        return pd.DataFrame(columns=columns)
    scores = pd.concat(frames, ignore_index=True)[columns]
    keys = ["budget", "method", "task", "seed", "env_frames", "episode"]
    return scores.sort_values(keys, kind="stable").reset_index(drop=True)


def write_scores(scores: pd.DataFrame, scores_dir: Path | str, experiment: str) -> list[Path]:
    """Write one ``<experiment>_<budget>.csv.gz`` per budget in `scores`.

    The gzip header carries mtime 0 and no file name, so equal scores give equal bytes and a
    committed score file only changes when the numbers do.
    """
    paths = []
    for budget, part in scores.groupby("budget", sort=True):
        path = Path(scores_dir) / f"{experiment}_{budget}.csv.gz"
        text = part.to_csv(index=False, lineterminator="\n")
        records.atomic_write_bytes(path, gzip.compress(text.encode("utf-8"), mtime=0))
        paths.append(path)
    return paths


def read_scores(path: Path | str) -> pd.DataFrame:
    """Read a score file written by `write_scores`."""
    try:
        return pd.read_csv(path)
    except (OSError, EOFError, gzip.BadGzipFile, pd.errors.ParserError) as error:
        raise RecordError(path, f"unreadable score file ({error})") from error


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


# -- table data ---------------------------------------------------------------------------------


@dataclass
class TableData:
    """Everything needed to render one table, with no formatting decided yet.

    Attributes:
        name: File stem, e.g. "table1_returns".
        title: First sentence of the caption.
        budget: Budget name of the runs.
        env_frames: Distinct final env-frame counts of the runs used.
        rows: Row ids in order (method ids or Table 2 groups).
        row_labels: Row id -> display text.
        columns: Column ids in order (tasks, "avg", or quantities).
        column_labels: Column id -> header text.
        stats: Sub-row ids in order; "paper" is the paper's numbers.
        stat_labels: Sub-row id -> text.
        cells: One row per (row, stat, column): value, std, low, high, n, status.
        bold_stat: The stat whose best value is bold.
        bold_axis: "column": best per column among rows; "row": best per row among
            `higher_is_better`'s columns.
        higher_is_better: Column -> direction, for the columns that take part in bolding.
        decimals: Column -> digits after the point.
        missing: (row, column) cells of the bold stat without a complete run.
        notes: Extra sentences for the caption.
    """

    name: str
    title: str
    budget: str
    env_frames: tuple[int, ...]
    rows: list[str]
    row_labels: dict[str, str]
    columns: list[str]
    column_labels: dict[str, str]
    stats: list[str]
    stat_labels: dict[str, str]
    cells: pd.DataFrame
    bold_stat: str
    bold_axis: str
    higher_is_better: dict[str, bool]
    decimals: dict[str, int]
    missing: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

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

    def seeds_per_cell(self) -> tuple[int, int]:
        """(fewest, most) seeds behind a cell of the bold stat that has data."""
        filled = self.cells[
            (self.cells["stat"] == self.bold_stat)
            & (self.cells["status"] == "ok")
            & self.cells["column"].isin(set(self.columns) - {"avg"})
        ]["n"]
        filled = filled[filled > 0]
        return (int(filled.min()), int(filled.max())) if len(filled) else (0, 0)


def _cell(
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
class _Runs:
    """Complete runs of one budget grouped by (method, task)."""

    by_cell: dict[tuple[str, str], list[RunRecord]]
    all: list[RunRecord]
    budget: str

    def get(self, method: str, task: str) -> list[RunRecord]:
        return self.by_cell.get((method, task), [])

    def env_frames(self, methods: Iterable[str]) -> tuple[int, ...]:
        wanted = set(methods)
        frames = {int(r.summary["env_frames"]) for r in self.all if run_identity(r)[0] in wanted}
        return tuple(sorted(frames))


def _group(runs: Sequence[RunRecord], budget: str | None) -> _Runs:
    chosen, budget = select_budget(runs, budget)
    by_cell: dict[tuple[str, str], list[RunRecord]] = {}
    complete = [run for run in chosen if run.complete]
    for run in complete:
        method, task, _ = run_identity(run)
        by_cell.setdefault((method, task), []).append(run)
    return _Runs(by_cell=by_cell, all=complete, budget=budget)


def _row_labels(methods: Sequence[str], runs: Sequence[RunRecord]) -> dict[str, str]:
    return {m: display_name(m, runs) for m in methods}


def _final_return(run: RunRecord) -> float:
    return float(returns.final_returns(run.eval)["final_return"].iloc[0])


def _paper_cells(
    reference: pd.DataFrame | None,
    methods: Sequence[str],
    columns: Sequence[str],
    with_std: bool = False,
) -> list[dict[str, Any]]:
    cells = []
    lookup = (
        {}
        if reference is None
        else {(r.method, r.task): r for r in reference.itertuples(index=False)}
    )
    for method in methods:
        for column in columns:
            hit = lookup.get((method, column))
            if hit is None:
                cells.append(_cell(method, "paper", column, status="n/r"))
                continue
            spread = (
                float(hit.std) if with_std and pd.notna(getattr(hit, "std", np.nan)) else np.nan
            )
            cells.append(_cell(method, "paper", column, float(hit.value), std=spread))
    return cells


def _avg_cell(row: str, stat: str, values: Sequence[float], n: int = 0) -> dict[str, Any]:
    # A row with a missing cell gets no average: averaging the rest would compare rows over
    # different task sets.
    if all(np.isfinite(v) for v in values):
        return _cell(row, stat, "avg", float(np.mean(values)), n=n)
    return _cell(row, stat, "avg", status="incomplete")


def _missing(cells: list[dict[str, Any]], stat: str) -> list[tuple[str, str]]:
    return [
        (c["row"], c["column"]) for c in cells if c["stat"] == stat and c["status"] == "missing"
    ]


def _budget_frames(run: RunRecord) -> int:
    budget = run.config.get("budget")
    if isinstance(budget, dict) and isinstance(budget.get("env_frames"), int | float):
        return int(budget["env_frames"])
    return int(run.summary["env_frames"])


def _action_repeat(run: RunRecord) -> int:
    env = run.config.get("env")
    if isinstance(env, dict) and isinstance(env.get("action_repeat"), int):
        return int(env["action_repeat"])
    return DEFAULT_ACTION_REPEAT


def table1_returns(
    runs: Sequence[RunRecord],
    budget: str | None = None,
    methods: Sequence[str] = TABLE1_METHODS,
    tasks: Sequence[str] = PAPER_TASKS,
    reference: dict[str, pd.DataFrame] | None = None,
    bootstrap_reps: int = stats.BOOTSTRAP_REPS,
) -> TableData:
    """Table 1, upper half: final evaluation return (methods.md §4.1).

    Sub-rows: best of seeds (the paper's statistic; Avg = mean over tasks), mean ± std over
    seeds (ddof 1), IQM with 95% stratified-bootstrap CI over seeds (Avg: IQM over all runs x
    tasks, stratified by task), and the paper's numbers.
    """
    grouped = _group(runs, budget)
    cells: list[dict[str, Any]] = []
    for method in methods:
        per_task: list[np.ndarray] = []
        for task in tasks:
            finals = np.array([_final_return(r) for r in grouped.get(method, task)])
            per_task.append(finals)
            n = finals.size
            if n == 0:
                cells += [_cell(method, s, task) for s in ("best", "mean", "iqm")]
                continue
            low, high = stats.stratified_bootstrap_ci(
                finals[:, None], stats.iqm, reps=bootstrap_reps
            )
            spread = float(finals.std(ddof=1)) if n > 1 else np.nan
            cells.append(_cell(method, "best", task, float(finals.max()), n=n))
            cells.append(_cell(method, "mean", task, float(finals.mean()), std=spread, n=n))
            cells.append(
                _cell(method, "iqm", task, stats.iqm(finals[:, None]), low=low, high=high, n=n)
            )
        complete = all(f.size for f in per_task)
        best = [float(f.max()) if f.size else np.nan for f in per_task]
        means = [float(f.mean()) if f.size else np.nan for f in per_task]
        cells.append(_avg_cell(method, "best", best))
        cells.append(_avg_cell(method, "mean", means))
        if complete:
            low, high = stats.stratified_bootstrap_ci(per_task, stats.iqm, reps=bootstrap_reps)
            cells.append(_cell(method, "iqm", "avg", stats.iqm(per_task), low=low, high=high))
        else:
            cells.append(_cell(method, "iqm", "avg", status="incomplete"))
    reference = reference or {}
    cells += _paper_cells(reference.get("table1_returns"), methods, [*tasks, "avg"])
    columns = [*tasks, "avg"]
    return TableData(
        name="table1_returns",
        title="Asymptotic evaluation return (final evaluation; higher is better)",
        budget=grouped.budget,
        env_frames=grouped.env_frames(methods),
        rows=list(methods),
        row_labels=_row_labels(methods, grouped.all),
        columns=columns,
        column_labels={c: TASK_LABELS.get(c, c) for c in columns},
        stats=["best", "mean", "iqm", "paper"],
        stat_labels={
            "best": "ours: best of seeds",
            "mean": "ours: mean ± std",
            "iqm": "ours: IQM [95% CI]",
            "paper": "paper: best of seeds",
        },
        cells=pd.DataFrame(cells, columns=CELL_COLUMNS),
        bold_stat="best",
        bold_axis="column",
        higher_is_better=dict.fromkeys(columns, True),
        decimals=dict.fromkeys(columns, 1),
        missing=_missing(cells, "best"),
    )


def table1_imagined(
    runs: Sequence[RunRecord],
    budget: str | None = None,
    methods: Sequence[str] = TABLE1_METHODS,
    tasks: Sequence[str] = PAPER_TASKS,
    reference: dict[str, pd.DataFrame] | None = None,
) -> TableData:
    """Table 1, lower half: imagined rewards over the final 10% of training (methods.md §4.2).

    Sub-rows: imagined reward on the episode scale (pooled over updates and seeds, mean ± std
    ddof 1), training-episode returns in the same window (secondary), the paper's numbers.
    Avg = mean over tasks of the means, as in the paper.
    """
    grouped = _group(runs, budget)
    cells: list[dict[str, Any]] = []
    for method in methods:
        means: dict[str, list[float]] = {"imagined": [], "training": []}
        for task in tasks:
            chosen = [r for r in grouped.get(method, task) if r.train is not None]
            imagined = [
                imagination.imagined_episode_rewards(r.train, _budget_frames(r), _action_repeat(r))
                for r in chosen
            ]
            training = [
                imagination.training_episode_returns(r.train, _budget_frames(r)) for r in chosen
            ]
            for stat, samples in (("imagined", imagined), ("training", training)):
                mean, spread, count = imagination.pooled_mean_std(samples)
                cells.append(
                    _cell(
                        method,
                        stat,
                        task,
                        mean,
                        std=spread,
                        n=sum(1 for s in samples if s.size),
                        status="ok" if count else "missing",
                    )
                )
                means[stat].append(mean)
        for stat, values in means.items():
            cells.append(_avg_cell(method, stat, values))
    reference = reference or {}
    cells += _paper_cells(reference.get("table1_imagined"), methods, [*tasks, "avg"], True)
    columns = [*tasks, "avg"]
    return TableData(
        name="table1_imagined",
        title="Imagined rewards over the final 10% of training, episode scale (mean ± std)",
        budget=grouped.budget,
        env_frames=grouped.env_frames(methods),
        rows=list(methods),
        row_labels=_row_labels(methods, grouped.all),
        columns=columns,
        column_labels={c: TASK_LABELS.get(c, c) for c in columns},
        stats=["imagined", "training", "paper"],
        stat_labels={
            "imagined": "ours: imagined reward",
            "training": "ours: training returns",
            "paper": "paper",
        },
        cells=pd.DataFrame(cells, columns=CELL_COLUMNS),
        bold_stat="imagined",
        bold_axis="column",
        higher_is_better=dict.fromkeys(columns, True),
        decimals=dict.fromkeys(columns, 1),
        missing=_missing(cells, "imagined"),
        notes=[
            "Imagined reward: 1000/action repeat times the mean predicted reward of the "
            "updates in the final 10% of env frames, pooled over updates and seeds."
        ],
    )


def _run_lpv(run: RunRecord, key: str, shared: bool) -> tuple[float, int]:
    """LPV of one run's probe states and the number of components used (NaN, 0 if absent).

    `shared`: read phase_probes.npz (the shared probe trajectories) instead of probes.npz.
    """
    path = run.phase_probes if shared else run.probes
    if path is None:
        return np.nan, 0
    try:
        with np.load(path) as probes:
            if key not in probes:
                return np.nan, 0
            states = phase_volume.phase_states(probes, key)
    except (OSError, ValueError, EOFError) as error:
        raise RecordError(path, f"unreadable probes ({error})") from error
    components = min(phase_volume.COMPONENTS, states.shape[1], states.shape[0] - 1)
    return phase_volume.log_phase_volume(states, components), components


def table2_phase_volume(
    runs: Sequence[RunRecord],
    budget: str | None = None,
    tasks: Sequence[str] = PAPER_TASKS,
    reference: dict[str, pd.DataFrame] | None = None,
) -> TableData:
    """Table 2: log phase volume of h^phys per task group, R2-Dreamer vs PH-Dreamer (§4.3).

    Columns: LPV of each model (mean over seeds, then over the group's tasks), Delta S (%),
    the difference in nats, and LPV of PH-Dreamer's projected x (ours only).
    """
    grouped = _group(runs, budget)
    baseline, method = control.REFERENCE_METHOD, "ph_dreamer"
    compared = [r for t in tasks for m in (baseline, method) for r in grouped.get(m, t)]
    # One source for the whole table: the shared trajectories of methods.md §4.3 once any run
    # has them (runs without are then missing), else each run's own final-evaluation episode.
    shared = any(r.phase_probes is not None for r in compared)
    per_task: dict[str, dict[str, float]] = {baseline: {}, method: {}, "ph_x": {}}
    seeds: dict[str, dict[str, int]] = {baseline: {}, method: {}, "ph_x": {}}
    used_components: set[int] = set()
    for task in tasks:
        for model, key, source in (
            (baseline, "deter_phys", baseline),
            (method, "deter_phys", method),
            ("ph_x", "ph_x", method),
        ):
            values = []
            for run in grouped.get(source, task):
                value, k = _run_lpv(run, key, shared)
                if np.isfinite(value):
                    values.append(value)
                    used_components.add(k)
            per_task[model][task] = float(np.mean(values)) if values else np.nan
            seeds[model][task] = len(values)
    cells: list[dict[str, Any]] = []
    # A group appears once any of its tasks is requested; its other tasks then show as missing.
    rows = [g for g, members in phase_volume.TASK_GROUPS.items() if set(members) & set(tasks)]
    lpv = {model: phase_volume.group_lpv(per_task[model]) for model in per_task}
    for group in rows:
        members = phase_volume.TASK_GROUPS[group]
        for model, column in ((baseline, "r2dreamer"), (method, "ph_dreamer"), ("ph_x", "ph_x")):
            n = min(seeds[model].get(t, 0) for t in members)
            cells.append(_cell(group, "ours", column, lpv[model][group], n=n))
        if np.isfinite(lpv[baseline][group]) and np.isfinite(lpv[method][group]):
            pct, nats = phase_volume.reduction(lpv[baseline][group], lpv[method][group])
            cells += [_cell(group, "ours", "delta_s", pct), _cell(group, "ours", "nats", nats)]
        else:
            cells += [_cell(group, "ours", c, status="incomplete") for c in ("delta_s", "nats")]
    paper = (reference or {}).get("table2_phase_volume")
    for group in rows:
        values = {}
        if paper is not None:
            for r in paper[paper["task"] == group].itertuples(index=False):
                name = r.method if r.metric == "log_phase_volume" else "delta_s"
                values[name] = float(r.value)
        for column in ("r2dreamer", "ph_dreamer", "delta_s"):
            if column in values:
                cells.append(_cell(group, "paper", column, values[column]))
            else:
                cells.append(_cell(group, "paper", column, status="n/r"))
        if "r2dreamer" in values and "ph_dreamer" in values:
            cells.append(_cell(group, "paper", "nats", values["r2dreamer"] - values["ph_dreamer"]))
        else:
            cells.append(_cell(group, "paper", "nats", status="n/r"))
        cells.append(_cell(group, "paper", "ph_x", status="n/r"))
    columns = ["r2dreamer", "ph_dreamer", "delta_s", "nats", "ph_x"]
    names = _row_labels([baseline, method], grouped.all)
    notes = [
        "LPV: sum of the log standard deviations of the top principal components of h^phys "
        "along the shared probe trajectories (burn-in 10 steps); mean over seeds, group (B) "
        "the mean of the three walker tasks. Delta S = 100 (LPV_R2 - LPV_PH) / |LPV_R2|."
    ]
    if compared and not shared:
        notes.append(
            "Shared probe trajectories not built (reproduce/phase_trajectories.py): states "
            "along each run's own first final-evaluation episode instead."
        )
    if used_components and used_components != {phase_volume.COMPONENTS}:
        notes.append(
            f"Components used: {sorted(used_components)} (fewer than "
            f"{phase_volume.COMPONENTS}: this budget's latent is smaller)."
        )
    return TableData(
        name="table2_phase_volume",
        title="Log phase volume (lower is better) and its relative reduction",
        budget=grouped.budget,
        env_frames=grouped.env_frames([baseline, method]),
        rows=rows,
        row_labels=dict(phase_volume.GROUP_LABELS),
        columns=columns,
        column_labels={
            "r2dreamer": names[baseline],
            "ph_dreamer": names[method],
            "delta_s": "Delta S (%)",
            "nats": "Delta (nats)",
            "ph_x": f"{names[method]} LPV_x",
        },
        stats=["ours", "paper"],
        stat_labels={"ours": "ours", "paper": "paper"},
        cells=pd.DataFrame(cells, columns=CELL_COLUMNS),
        bold_stat="ours",
        bold_axis="row",
        higher_is_better={"r2dreamer": False, "ph_dreamer": False},
        decimals={"r2dreamer": 3, "ph_dreamer": 3, "delta_s": 2, "nats": 3, "ph_x": 3},
        missing=[
            (c["row"], c["column"])
            for c in cells
            if c["stat"] == "ours" and c["status"] == "missing"
        ],
        notes=notes,
    )


def _energy_cells(
    grouped: _Runs, methods: Sequence[str], tasks: Sequence[str], reference: pd.DataFrame | None
) -> tuple[list[dict[str, Any]], list[tuple[str, str]]]:
    """Table 3 cells (tec, tec_change, msj, msj_change) for ours and the paper."""
    per_run = []
    for method in [*methods, control.REFERENCE_METHOD]:
        for task in tasks:
            for run in grouped.get(method, task):
                per_run.append(control.final_energy(run.eval))
    columns = ["method", "task", "seed", *control.METRICS]
    energy = pd.concat(per_run, ignore_index=True) if per_run else pd.DataFrame(columns=columns)
    energy = energy.drop_duplicates(["method", "task", "seed"])
    per_task = energy.groupby(["method", "task"])[list(control.METRICS)].mean().reset_index()
    cells: list[dict[str, Any]] = []
    missing: list[tuple[str, str]] = []
    for metric in control.METRICS:
        scored = control.normalised_scores(per_task, tasks, metric).set_index("method")
        for method in methods:
            if method in scored.index and np.isfinite(scored.loc[method, "aggregate"]):
                n = int(energy[energy["method"] == method].groupby("task").size().min())
                cells.append(_cell(method, "ours", metric, scored.loc[method, "aggregate"], n=n))
                cells.append(
                    _cell(method, "ours", f"{metric}_change", scored.loc[method, "change_pct"], n=n)
                )
            else:
                cells += [
                    _cell(method, "ours", c, status="incomplete")
                    for c in (metric, f"{metric}_change")
                ]
            measured = set(
                per_task[(per_task["method"] == method) & per_task[metric].notna()]["task"]
            )
            missing += [(method, t) for t in tasks if t not in measured]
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
                    _cell(method, "paper", c, status="n/r") for c in (metric, f"{metric}_change")
                ]
                continue
            cells.append(_cell(method, "paper", metric, value))
            change = control.paper_change(value, base) if base is not None else np.nan
            cells.append(
                _cell(
                    method,
                    "paper",
                    f"{metric}_change",
                    change,
                    status="ok" if base is not None else "n/r",
                )
            )
    return cells, sorted(set(missing), key=lambda c: (methods.index(c[0]), tasks.index(c[1])))


_ENERGY_COLUMNS = ["tec", "tec_change", "msj", "msj_change"]
_ENERGY_LABELS = {
    "tec": "TEC",
    "tec_change": "TEC vs R2 (%)",
    "msj": "MSJ",
    "msj_change": "MSJ vs R2 (%)",
    "return": "Return (mean, Avg)",
}
_ENERGY_NOTE = (
    "TEC (alpha = beta = 1) and MSJ of the final evaluation, mean over seeds per "
    "task, normalised per task by R2-Dreamer (= 100) and averaged over tasks; "
    "'vs R2' = aggregate - 100. The paper's normaliser is unknown: compare the "
    "changes, not the absolute values; the paper's changes are derived from its "
    "reported numbers."
)


def table3_energy(
    runs: Sequence[RunRecord],
    budget: str | None = None,
    methods: Sequence[str] = TABLE3_METHODS,
    tasks: Sequence[str] = PAPER_TASKS,
    reference: dict[str, pd.DataFrame] | None = None,
) -> TableData:
    """Table 3: cross-task normalised TEC and MSJ and their change vs R2-Dreamer (§4.4-§4.6)."""
    grouped = _group(runs, budget)
    cells, missing = _energy_cells(
        grouped, methods, tasks, (reference or {}).get("table3_energy_smoothness")
    )
    return TableData(
        name="table3_energy",
        title="Control efficiency (TEC) and smoothness (MSJ), cross-task normalised "
        "(lower is better)",
        budget=grouped.budget,
        env_frames=grouped.env_frames(methods),
        rows=list(methods),
        row_labels=_row_labels(methods, grouped.all),
        columns=list(_ENERGY_COLUMNS),
        column_labels={c: _ENERGY_LABELS[c] for c in _ENERGY_COLUMNS},
        stats=["ours", "paper"],
        stat_labels={"ours": "ours", "paper": "paper"},
        cells=pd.DataFrame(cells, columns=CELL_COLUMNS),
        bold_stat="ours",
        bold_axis="column",
        higher_is_better={"tec": False, "msj": False},
        decimals=dict.fromkeys(_ENERGY_COLUMNS, 2),
        missing=missing,
        notes=[_ENERGY_NOTE],
    )


def ablations(
    runs: Sequence[RunRecord],
    budget: str | None = None,
    methods: Sequence[str] = ABLATION_METHODS,
    tasks: Sequence[str] = PAPER_TASKS,
    reference: dict[str, pd.DataFrame] | None = None,
) -> TableData:
    """Ablations: Table 3's PH-Dreamer rows plus the mean final return averaged over tasks."""
    grouped = _group(runs, budget)
    cells, missing = _energy_cells(
        grouped, methods, tasks, (reference or {}).get("table3_energy_smoothness")
    )
    for method in methods:
        means = []
        for task in tasks:
            finals = [_final_return(r) for r in grouped.get(method, task)]
            means.append(float(np.mean(finals)) if finals else np.nan)
            if not finals:
                missing.append((method, task))
        n = min(len(grouped.get(method, t)) for t in tasks)
        avg = _avg_cell(method, "ours", means, n=n)
        avg["column"] = "return"
        cells.append(avg)
        # The paper reports no returns for the ablations, and only best-of-seeds for the others.
        cells.append(_cell(method, "paper", "return", status="n/r"))
    columns = [*_ENERGY_COLUMNS, "return"]
    return TableData(
        name="ablations",
        title="Ablations of PH-Dreamer: TEC and MSJ as in Table 3, and the mean final return",
        budget=grouped.budget,
        env_frames=grouped.env_frames(methods),
        rows=list(methods),
        row_labels=_row_labels(methods, grouped.all),
        columns=columns,
        column_labels={c: _ENERGY_LABELS[c] for c in columns},
        stats=["ours", "paper"],
        stat_labels={"ours": "ours", "paper": "paper"},
        cells=pd.DataFrame(cells, columns=CELL_COLUMNS),
        bold_stat="ours",
        bold_axis="column",
        higher_is_better={"tec": False, "msj": False, "return": True},
        decimals={**dict.fromkeys(_ENERGY_COLUMNS, 2), "return": 1},
        missing=sorted(set(missing), key=lambda c: (methods.index(c[0]), tasks.index(c[1]))),
        notes=[_ENERGY_NOTE, "Return: mean over seeds of the final return, averaged over tasks."],
    )
