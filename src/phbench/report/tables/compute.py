"""The compute table: what the complete runs took to train, per method and per machine
(docs/metrics.md §13)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from phbench.report.tabledata import cell
from phbench.report.tables.spec import Column, Computed, Context, Stat, TableSpec, labels
from phbench.rundir import manifest, records

UNKNOWN_MACHINE = "machine unknown or mixed"
ALL_METHODS_ROW = "all"


def compute_cells(context: Context) -> Computed:
    """Per method and per machine (one sub-row each): the run count, the training hours per run
    (mean ± sample std) and in all, and a last row over every method. The machine is the one
    every start of a run names in its manifest (`manifest.trained_on`); the hours are
    summary.json's ``wall_s``, which score.json copies (runs without one are left out and
    counted in the caption)."""
    methods = context.rows
    chosen = [r for r in context.selection.of(methods) if r.task in context.tasks]
    timed = [r for r in chosen if r.score.get("wall_s") is not None]
    machine_by_run = {r.name: manifest.trained_on(r.folder) or UNKNOWN_MACHINE for r in timed}
    machines = sorted(set(machine_by_run.values()), key=lambda m: (m == UNKNOWN_MACHINE, m))
    methods_timed = [m for m in methods if any(r.method == m for r in timed)]
    rows = [*methods_timed, ALL_METHODS_ROW] if methods_timed else []
    cells = [
        c
        for row in rows
        for machine in machines
        for c in _machine_cells(
            row,
            machine,
            [
                float(r.score["wall_s"]) / 3600
                for r in timed
                if row in (ALL_METHODS_ROW, r.method) and machine_by_run[r.name] == machine
            ],
        )
    ]
    facts = {
        "unknown": UNKNOWN_MACHINE,
        "threads": threads_text(timed),
        "untimed": len(chosen) - len(timed),
    }
    return Computed(
        cells,
        rows=rows,
        row_labels=labels(methods_timed) | {ALL_METHODS_ROW: "All methods"},
        stats=tuple(Stat(m, m) for m in machines),
        facts=facts,
    )


def _machine_cells(row: str, machine: str, hours: list[float]) -> list[dict[str, Any]]:
    """The cells of one method (or all) on one machine from its runs' hours; none where no run
    of it trained there (the table is sparse: that sub-row is left out)."""
    if not hours:
        return []
    values, n = np.asarray(hours), len(hours)
    spread = float(values.std(ddof=1)) if n > 1 else np.nan
    return [
        cell(row, machine, "runs", float(n), n=n),
        cell(row, machine, "hours", float(values.mean()), std=spread, n=n),
        cell(row, machine, "total", float(values.sum()), n=n),
    ]


def threads_text(runs: Sequence) -> str:
    """How many runs used each torch thread count (their manifest config's, as their last start
    set it): counts in order, then torch's default (null: every core), then unrecorded."""
    counts = Counter(torch_threads(r.folder) for r in runs)

    def order(threads: int | None | str) -> tuple[int, int]:
        return (0, threads) if isinstance(threads, int) else (1 if threads is None else 2, 0)

    def label(threads: int | None | str) -> str:
        return {None: "torch default", "?": "not recorded"}.get(threads, str(threads))

    return ", ".join(
        f"{label(t)} ({counts[t]} run{'' if counts[t] == 1 else 's'})"
        for t in sorted(counts, key=order)
    )


def torch_threads(folder: Path) -> int | None | str:
    """`torch_threads` of a score folder's manifest config: an int, None (torch's default), or
    "?" where the manifest or the key is missing."""
    try:
        config = manifest.recorded_config(folder)
    except records.RecordError:
        config = None
    if config is None or "torch_threads" not in config:
        return "?"
    return config["torch_threads"]


COMPUTE = TableSpec(
    name="compute",
    compute=compute_cells,
    columns=(
        Column("runs", "Runs", 0),
        Column("hours", "Training h per run", 2),
        Column("total", "Training h in all", 1),
    ),
    bold_stat="",
    sparse=True,
)
