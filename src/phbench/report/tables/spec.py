"""What a table is: a `TableSpec` (columns, sub-rows, bolding, missing-cell rule, caption
template) and the one function that turns a spec and a `Context` into `TableData`.

Every table's `compute(context) -> Computed` returns its cells and the facts its caption
template needs; `build` does the rest the same way for every table, so adding a table is one spec,
one compute function and one entry in ``captions.toml``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any

import pandas as pd

from phbench.metrics import control, stats
from phbench.report import catalog
from phbench.report.catalog import PH_METHOD
from phbench.report.selection import Selection
from phbench.report.tabledata import MIN_CI_SEEDS, TableData

CAPTIONS_FILE = Path(__file__).with_name("captions.toml")


@dataclass(frozen=True)
class Column:
    """One column: its id, header (a template over the facts), digits after the point, and
    its direction for bolding (None: not bolded)."""

    id: str
    label: str
    decimals: int = 1
    higher_is_better: bool | None = None


@dataclass(frozen=True)
class TaskColumns:
    """A column per task, plus "avg" when there are several (the paper's Avg column)."""

    decimals: int = 1
    higher_is_better: bool | None = None

    def resolve(self, tasks: Sequence[str]) -> tuple[Column, ...]:
        ids = [*tasks, "avg"] if len(tasks) > 1 else list(tasks)
        return tuple(
            Column(c, catalog.task_label(c), self.decimals, self.higher_is_better) for c in ids
        )


@dataclass(frozen=True)
class Stat:
    """One sub-row: its id, label (a template over the facts), whether its cells carry an
    interval, and whether it is left out when none of its cells holds a number (the caption
    then sees the fact ``<id>_shown`` false)."""

    id: str
    label: str
    ci: bool = False
    optional: bool = False


OURS_PAPER = (Stat("ours", "ours"), Stat("paper", "paper"))


@dataclass(frozen=True)
class Context:
    """What every table is built from: the runs' compact scores, the rows (methods, in the
    experiment's order), the tasks, and what some tables read besides: the paper's numbers
    (by file stem), the trivial policies' returns, the grid's seeds."""

    selection: Selection
    rows: tuple[str, ...]
    tasks: tuple[str, ...]
    reference: Mapping[str, pd.DataFrame] = field(default_factory=dict)
    policy_returns: pd.DataFrame | None = None
    seeds: tuple[int, ...] = ()
    bootstrap_reps: int = stats.BOOTSTRAP_REPS
    paper: pd.DataFrame | None = None  # the spec's own reference numbers, set by `build`

    @property
    def task_columns(self) -> list[str]:
        return [c.id for c in TaskColumns().resolve(self.tasks)]


@dataclass
class Computed:
    """A table's data as its compute function finds it. `rows`, `row_labels` and `stats` replace
    the context's rows, their display names and the spec's sub-rows where given;
    `protocol_methods` are the methods whose runs the caption's protocol describes (default:
    the context's rows); `facts` fill the caption template."""

    cells: list[dict[str, Any]]
    rows: list[str] | None = None
    row_labels: dict[str, str] | None = None
    stats: tuple[Stat, ...] | None = None
    protocol_methods: Sequence[str] | None = None
    facts: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TableSpec:
    """One table. `missing`: ``bold`` names the bold sub-row's cells without a number in the
    footnote; ``runless`` names the (row, task) pairs without a run. `rows_from`: the paper
    experiment whose methods are the rows where that experiment files its runs in the folder
    being reported; `row_order` reorders the rows it is given."""

    name: str
    compute: Callable[[Context], Computed]
    columns: tuple[Column, ...] | TaskColumns
    stats: tuple[Stat, ...] = OURS_PAPER
    bold_stat: str = "ours"
    bold_axis: str = "column"
    missing: str = "bold"
    sparse: bool = False
    reference: str | None = None
    rows_from: str | None = None
    row_order: Callable[[Sequence[str]], list[str]] | None = None


def labels(methods: Sequence[str]) -> dict[str, str]:
    return {m: catalog.display_name(m) for m in methods}


def common_facts(context: Context) -> dict[str, Any]:
    """Facts every caption may use."""
    return {
        "min_ci_seeds": MIN_CI_SEEDS,
        "min_bootstrap_seeds": stats.MIN_BOOTSTRAP_SEEDS,
        "several_tasks": len(context.tasks) > 1,
        "base": catalog.display_name(control.REFERENCE_METHOD),
        "ph": catalog.display_name(PH_METHOD),
    }


def build(spec: TableSpec, context: Context) -> TableData:
    """The table `spec` describes, from `context`."""
    context = replace(context, paper=context.reference.get(spec.reference or ""))
    computed = spec.compute(context)
    facts = common_facts(context) | computed.facts
    cells, shown = computed.cells, []
    for stat in computed.stats or spec.stats:
        if stat.optional:
            facts[f"{stat.id}_shown"] = any(
                c["stat"] == stat.id and c["status"] == "ok" for c in cells
            )
            if not facts[f"{stat.id}_shown"]:
                cells = [c for c in cells if c["stat"] != stat.id]
                continue
        shown.append(stat)
    columns = (
        spec.columns.resolve(context.tasks)
        if isinstance(spec.columns, TaskColumns)
        else spec.columns
    )
    rows = list(context.rows) if computed.rows is None else computed.rows
    missing = (
        [(m, t) for m in context.rows for t in context.tasks if not context.selection.runs(m, t)]
        if spec.missing == "runless"
        else []
    )
    caption = captions()[spec.name]
    return TableData(
        name=spec.name,
        title=caption_text(caption["title"], facts),
        protocol=context.selection.protocol(
            context.rows if computed.protocol_methods is None else computed.protocol_methods
        ),
        rows=rows,
        row_labels=labels(rows) if computed.row_labels is None else computed.row_labels,
        columns=[c.id for c in columns],
        column_labels={c.id: c.label.format_map(facts) for c in columns},
        cells=cells,
        higher_is_better={
            c.id: c.higher_is_better for c in columns if c.higher_is_better is not None
        },
        decimals={c.id: c.decimals for c in columns},
        stats=[s.id for s in shown],
        stat_labels={s.id: s.label.format_map(facts) for s in shown},
        bold_stat=spec.bold_stat,
        bold_axis=spec.bold_axis,
        ci_stats=tuple(s.id for s in shown if s.ci),
        missing=missing,
        notes=[note for entry in caption.get("notes", []) if (note := caption_text(entry, facts))],
        sparse=spec.sparse,
    )


@cache
def captions() -> dict[str, Any]:
    """Every table's caption template (``captions.toml``)."""
    with CAPTIONS_FILE.open("rb") as f:
        return tomllib.load(f)


def caption_text(entry: str | Mapping[str, Any], facts: Mapping[str, Any]) -> str:
    """The text of one caption entry: a string template, or a table with ``text`` (a template)
    or ``parts`` (entries joined without a separator), kept only ``when`` a fact is true or
    ``unless`` it is, with ``each`` repeated over a list of fact dicts (joined by spaces), or
    ``use``: the shared entry of that name. Empty when left out."""
    if isinstance(entry, str):
        return entry.format_map(facts)
    if "use" in entry:
        return caption_text(captions()["shared"][entry["use"]], facts)
    if "when" in entry and not facts[entry["when"]]:
        return ""
    if "unless" in entry and facts[entry["unless"]]:
        return ""
    if "each" in entry:
        body = {k: v for k, v in entry.items() if k != "each"}
        return " ".join(caption_text(body, {**facts, **item}) for item in facts[entry["each"]])
    if "parts" in entry:
        return "".join(caption_text(part, facts) for part in entry["parts"])
    return entry["text"].format_map(facts)
