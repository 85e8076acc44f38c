"""Every table and figure of one experiment folder, from its compact scores.

The flow of ``make tables-from-records`` and ``make study`` (and of each reproduce script):

1. `collect`: complete runs under ``<runs root>/<experiment>`` (if any) are exported to compact
   scores (`export.export_runs`), then the scores of the budget are loaded
   (`selection.load`), so a fresh clone with only the committed scores builds the same tables
   as the machine that trained the runs;
2. `build_tables`: the rows of each table come from the experiment configs
   (`catalog`): a paper table uses its own experiment's methods when that experiment files its
   runs in this folder, otherwise the folder's experiment's methods;
3. `write_tables` / `write_figures`: into ``<tables root>/<experiment>/<budget>/`` and
   ``<figures root>/<experiment>/<budget>/``; a table with fewer filled cells than the file it
   would replace is refused (`EmptierTable`) unless forced.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from phbench.paths import FIGURES_ROOT, RUNS_ROOT, SCORES_ROOT, TABLES_ROOT
from phbench.report import catalog, render, selection, trivial_policies
from phbench.report.figures import writer
from phbench.report.selection import Selection
from phbench.report.tabledata import TableData
from phbench.report.tables import SPECS, TABLES, build_table, load_reference
from phbench.rundir import export

REFERENCE_DIR = Path("results/reference")
POLICIES_DIR = trivial_policies.POLICIES_DIR


class EmptierTable(RuntimeError):
    """A table would replace a file holding more numbers; the message names both counts."""


def out_dir(root: Path | str, experiment: str, budget: str) -> Path:
    """``<root>/<experiment>/<budget>``: where an experiment's tables or figures go."""
    return Path(root) / experiment / budget


def collect(
    experiment: str,
    budget: str | None = None,
    tasks: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    runs_root: Path | str = RUNS_ROOT,
    scores_root: Path | str = SCORES_ROOT,
) -> Selection:
    """Export the folder's complete runs (if any) to compact scores, then load the selection.

    Raises:
        SelectionError: Nothing to build from, several budgets, duplicates, differing configs.
        RecordError: A run or score file that cannot be read, named.
    """
    runs_dir = Path(runs_root) / experiment
    if runs_dir.is_dir():
        for folder in export.export_runs(runs_dir, scores_root, experiment):
            print(f"scores: {folder}")
    return selection.load(scores_root, experiment, budget, tasks, seeds)


def rows(table: str, experiment: str) -> tuple[str, ...]:
    """The methods (rows) of a table for the runs filed in folder `experiment`: its paper
    experiment's (`TableSpec.rows_from`) where that experiment files its runs there, else the
    folder's experiment's, in the spec's `row_order`."""
    spec = SPECS[table]
    if spec.rows_from and catalog.experiment(spec.rows_from).experiment_name == experiment:
        return catalog.experiment(spec.rows_from).methods
    found = catalog.experiment_for_folder(experiment)
    methods = found.methods if found else tuple(catalog.method_order())
    return tuple(spec.row_order(methods)) if spec.row_order else methods


def grid_tasks(experiment: str) -> tuple[str, ...] | None:
    """The tasks whose scores an experiment folder's tables are built from: its config's grid
    (None, every task, where the folder has none), so that a task's runs trained before it
    joins the grid change nothing."""
    found = catalog.experiment_for_folder(experiment)
    return found.tasks if found and found.tasks else None


def columns(experiment: str, chosen: Selection) -> tuple[str, ...]:
    """The tasks (columns): the experiment's grid, else those the scores hold."""
    grid = grid_tasks(experiment)
    if grid:
        return grid
    order = list(catalog.paper_tasks())
    return tuple(sorted({r.task for r in chosen.records}, key=lambda t: (t not in order, t)))


def build_tables(
    chosen: Selection,
    names: Sequence[str] = TABLES,
    tasks: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    reference_dir: Path | str | None = REFERENCE_DIR,
    policies_dir: Path | str | None = POLICIES_DIR,
) -> list[TableData]:
    """The named tables of a selection; `methods` replaces every table's rows when given. A table
    without rows (energy alignment when no method has an energy model) is left out."""
    tasks = tuple(tasks or columns(chosen.experiment, chosen))
    unknown = [name for name in names if name not in SPECS]
    if unknown:
        raise ValueError(f"unknown table '{unknown[0]}'; valid: {', '.join(TABLES)}")
    reference = load_reference(reference_dir)
    policies = trivial_policies.load_returns(policies_dir, tasks)
    seeds = grid_seeds(chosen)
    built = [
        build_table(
            name,
            chosen,
            tuple(methods) if methods else rows(name, chosen.experiment),
            tasks,
            reference=reference,
            policy_returns=policies,
            seeds=seeds,
        )
        for name in names
    ]
    return [data for data in built if data.rows]  # e.g. no method with an energy model


def grid_seeds(chosen: Selection) -> tuple[int, ...]:
    """The seeds a table of single runs shows: those the selection was loaded for, else the
    experiment's grid seeds and any other seed the scores hold, in order."""
    if chosen.seeds is not None:
        return chosen.seeds
    found = catalog.experiment_for_folder(chosen.experiment)
    grid = set(found.seeds) if found else set()
    return tuple(sorted(grid | {r.seed for r in chosen.records}))


def filled_cells(csv_text: str) -> int:
    """Numbers in our (non-paper) sub-rows of a table CSV written by `render.to_csv`."""
    frame = pd.read_csv(io.StringIO(csv_text), comment="#", dtype=str, keep_default_na=False)
    ours = frame[~frame["statistic"].str.startswith("paper")]
    body = ours.drop(columns=["id", "row", "statistic"])
    marks = {*render.MARKS.values(), ""}
    return int(body.map(lambda text: text not in marks).to_numpy().sum())


def write_tables(built: Sequence[TableData], out: Path | str, force: bool = False) -> list[Path]:
    """Write each table's CSV, LaTeX and Markdown into `out`; refuse to replace a fuller table.

    Raises:
        EmptierTable: If a table has fewer filled cells than the CSV it would replace (nothing
            of the batch is written then), unless `force`.
    """
    out = Path(out)
    for data in built:
        existing = out / f"{data.name}.csv"
        if not force and existing.exists():
            before, after = filled_cells(existing.read_text()), filled_cells(render.to_csv(data))
            if after < before:
                raise EmptierTable(
                    f"{existing} holds {before} numbers, the new {data.name} {after}: not "
                    "replaced (pass --force to replace it anyway)"
                )
    paths = []
    for data in built:
        paths += render.write_table(data, out)
    return paths


def write_figures(
    chosen: Selection,
    out: Path | str,
    tasks: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    policies_dir: Path | str | None = POLICIES_DIR,
) -> list[Path]:
    """Learning curves, Figure 2 per task and Figure 3 of a selection, into `out`; `methods`
    (default: Table 1's rows) are the learning curves' methods; the curves show the baseline
    policies' returns found in `policies_dir`."""
    tasks = tuple(tasks or columns(chosen.experiment, chosen))
    methods = tuple(methods or rows("table1_returns", chosen.experiment))
    present = [m for m in methods if any(chosen.runs(m, t) for t in tasks)]
    order = catalog.method_order()  # figures list methods in the paper's order
    present.sort(key=lambda m: order.index(m) if m in order else len(order))
    base = trivial_policies.load_returns(policies_dir, tasks)
    return writer.figures_from_selection(chosen, out, present, tasks, base)


def report(
    experiment: str,
    budget: str | None = None,
    seeds: Sequence[int] | None = None,
    runs_root: Path | str = RUNS_ROOT,
    scores_root: Path | str = SCORES_ROOT,
    tables_root: Path | str = TABLES_ROOT,
    figures_root: Path | str = FIGURES_ROOT,
    reference_dir: Path | str | None = REFERENCE_DIR,
    force: bool = False,
    policies_dir: Path | str | None = POLICIES_DIR,
) -> list[Path]:
    """Every table and figure of one experiment folder and budget; returns the paths written."""
    chosen = collect(experiment, budget, grid_tasks(experiment), seeds, runs_root, scores_root)
    built = build_tables(chosen, reference_dir=reference_dir, policies_dir=policies_dir)
    paths = write_tables(built, out_dir(tables_root, experiment, chosen.budget), force)
    paths += write_figures(
        chosen, out_dir(figures_root, experiment, chosen.budget), policies_dir=policies_dir
    )
    return paths
