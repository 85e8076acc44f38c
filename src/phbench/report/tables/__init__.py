"""Every table of an experiment as data: one `TableSpec` each, built the same way (`spec.build`)
from the runs' compact scores; captions are templates in ``captions.toml``.

To add a table: a compute function and its spec in the module of its kind, its caption in
``captions.toml``, and its spec in `SPECS` (the order tables are written in).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from phbench.metrics import stats
from phbench.report.selection import Selection
from phbench.report.tabledata import TableData
from phbench.report.tables.compute import COMPUTE
from phbench.report.tables.energy import (
    ABLATIONS,
    DIFFERENCES,
    ENERGY_ALIGNMENT,
    TABLE3_ENERGY,
)
from phbench.report.tables.per_run import DIAGNOSTICS, RUNS
from phbench.report.tables.phase_volume import TABLE2_PHASE_VOLUME
from phbench.report.tables.returns import TABLE1_IMAGINED, TABLE1_RETURNS, VERSUS_BASELINES
from phbench.report.tables.spec import Context, TableSpec, build
from phbench.report.tables.summary import SUMMARY

SPECS: dict[str, TableSpec] = {
    spec.name: spec
    for spec in (
        SUMMARY,
        TABLE1_RETURNS,
        TABLE1_IMAGINED,
        TABLE2_PHASE_VOLUME,
        TABLE3_ENERGY,
        ABLATIONS,
        ENERGY_ALIGNMENT,
        DIFFERENCES,
        VERSUS_BASELINES,
        RUNS,
        DIAGNOSTICS,
        COMPUTE,
    )
}
TABLES = tuple(SPECS)


def load_reference(reference_dir: Path | str | None) -> dict[str, pd.DataFrame]:
    """The paper's numbers the specs name (``<reference_dir>/<stem>.csv``, results/reference/),
    by file stem; {} when `reference_dir` is None."""
    if reference_dir is None:
        return {}
    stems = sorted({spec.reference for spec in SPECS.values() if spec.reference})
    paths = {stem: Path(reference_dir) / f"{stem}.csv" for stem in stems}
    return {stem: pd.read_csv(path) for stem, path in paths.items() if path.exists()}


def build_table(
    name: str,
    selection: Selection,
    rows: Sequence[str],
    tasks: Sequence[str],
    *,
    reference: dict[str, pd.DataFrame] | None = None,
    policy_returns: pd.DataFrame | None = None,
    seeds: Sequence[int] = (),
    bootstrap_reps: int = stats.BOOTSTRAP_REPS,
) -> TableData:
    """Table `name` of `selection` with these rows (methods) and tasks.

    Raises:
        ValueError: An unknown table, naming the valid ones.
    """
    if name not in SPECS:
        raise ValueError(f"unknown table '{name}'; valid: {', '.join(TABLES)}")
    spec = SPECS[name]
    context = Context(
        selection=selection,
        rows=tuple(rows),
        tasks=tuple(tasks),
        reference=reference or {},
        policy_returns=policy_returns,
        seeds=tuple(seeds),
        bootstrap_reps=bootstrap_reps,
    )
    return build(spec, context)
