"""Render `TableData` as CSV, LaTeX and Markdown, laid out like the paper.

Layout (the same for every table): one block of sub-rows per method (or task group), our
statistics first and the paper's reported numbers last, in a sub-row labelled "paper"; columns in
the paper's order with an Avg column where the paper has one and the table has several tasks.
The best value of the primary statistic is bold. Marks: ``--`` = no complete run for the cell (for
an average: some of its cells have none, so it is not computed from the rest), ``n/r`` = not
reported by the paper, ``n/a`` = does not apply to the run, ``n/m`` = not measured (a run's
diagnostics), ``n/b`` = no baseline episodes for the task, ``nan`` = undefined for the run;
``(n=k)`` stands for a confidence interval over fewer than 3 seeds. The caption says what was run
(env frames, model, train ratio, seeds per cell) and whether that is the paper's protocol.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from phbench.report import catalog
from phbench.report.tabledata import MIN_CI_SEEDS, TableData
from phbench.rundir import records

# Status of a cell that holds no number -> its mark, and the legend of each mark.
MARKS = {
    "missing": "--",
    "n/r": "n/r",
    "n/a": "n/a",
    "n/m": "n/m",
    "n/b": "n/b",
    "n/l": "n/l",
    "nan": "nan",
}
_LEGEND = {
    "missing": "no complete run for the cell (for an average: for one of its cells)",
    "n/r": "not reported in the paper",
    "n/a": "does not apply to the run (no energy model; no evaluation before the last)",
    "n/m": "not measured (the run's checkpoint was gone before reproduce/diagnose.py ran)",
    "n/b": "no baseline episodes for the task (for an average: for one of its tasks; "
    "reproduce/trivial_policies.py <task> --write measures them)",
    "nan": "undefined for the run (e.g. the Pearson r of a constant energy)",
    "n/l": "not in the run's committed records (exported before the column was kept)",
}
_ALWAYS_IN_LEGEND = ("missing", "n/r")
_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def latex_escape(text: str) -> str:
    """Escape LaTeX's special characters (and write ± as math)."""
    escaped = "".join(_LATEX_SPECIAL.get(char, char) for char in text)
    return escaped.replace("±", r"$\pm$")


def _number(value: float, decimals: int) -> str:
    """`value` at `decimals` digits; a value that rounds to zero prints without a sign."""
    text = f"{value:.{decimals}f}"
    return text.lstrip("-") if float(text) == 0 else text


def format_cell(cell: dict, decimals: int, interval: bool = False) -> str:
    """Text of one cell: value, ``± std`` and ``[low, high]`` where present, or a status mark.

    `interval`: the cell's stat carries a confidence interval; with fewer than `MIN_CI_SEEDS`
    seeds the seed count ``(n=k)`` is printed in its place.
    """
    if cell["status"] != "ok":
        return MARKS[cell["status"]]
    text = _number(cell["value"], decimals)
    if np.isfinite(cell["std"]):
        text += f" ± {_number(cell['std'], decimals)}"
    if np.isfinite(cell["low"]) and np.isfinite(cell["high"]):
        text += f" [{_number(cell['low'], decimals)}, {_number(cell['high'], decimals)}]"
    elif interval and 0 < cell["n"] < MIN_CI_SEEDS:
        text += f" (n={int(cell['n'])})"
    return text


def bold_cells(data: TableData) -> set[tuple[str, str]]:
    """(row, column) cells of the bold stat holding the best value (ties: all of them)."""
    ours = data.cells[(data.cells["stat"] == data.bold_stat) & (data.cells["status"] == "ok")]
    ours = ours[ours["column"].isin(list(data.higher_is_better))]
    # Compare at the printed precision, so two cells that read the same are both bold.
    ours = ours.assign(
        shown=[
            round(v, data.decimals[c]) for v, c in zip(ours["value"], ours["column"], strict=True)
        ]
    )
    key = "column" if data.bold_axis == "column" else "row"
    best = set()
    for _, part in ours.groupby(key):
        directions = {data.higher_is_better[c] for c in part["column"]}
        if len(directions) != 1:
            raise ValueError(
                f"{data.name}: mixed bolding directions within {key} {part[key].iloc[0]}"
            )
        target = part["shown"].max() if directions.pop() else part["shown"].min()
        best |= {
            (r, c)
            for r, c, v in zip(part["row"], part["column"], part["shown"], strict=True)
            if v == target
        }
    return best


def caption(data: TableData) -> str:
    """Caption text (plain): title, what was run, whether it is the paper's protocol, notes."""
    parts = [
        f"{data.title}.",
        f"Ours: {data.protocol.text()}.",
        data.protocol.verdict(),
    ]
    return " ".join(parts + data.notes)


def footnote(data: TableData) -> str:
    """Legend of the marks and the list of cells without a complete run."""
    present = set(data.cells["status"])
    marks = [s for s in MARKS if s in _ALWAYS_IN_LEGEND or s in present]
    text = "; ".join(f"{MARKS[s]}: {_LEGEND[s]}" for s in marks) + ". "
    text += "Where each method departs from its paper and reference code: its card in "
    text += "docs/methods/ (also listed in each run's manifest.json)."
    if data.missing:
        names = [
            f"{data.row_labels.get(r, r)} / {data.column_labels.get(c, catalog.task_label(c))}"
            for r, c in data.missing
        ]
        text += " No complete run: " + "; ".join(names) + "."
    return text


def display_frame(data: TableData, latex: bool = False) -> pd.DataFrame:
    """The table as strings: index (row label, stat label), one column per `data.columns`."""
    bold = bold_cells(data)
    lookup = {(r.row, r.stat, r.column): r._asdict() for r in data.cells.itertuples(index=False)}
    body, index = [], []
    for row, stat in data.sub_rows():
        line = []
        for column in data.columns:
            cell = lookup.get((row, stat, column))
            text = (
                format_cell(cell, data.decimals[column], stat in data.ci_stats) if cell else "n/r"
            )
            if latex:
                text = latex_escape(text)
                if stat == data.bold_stat and (row, column) in bold:
                    text = rf"\textbf{{{text}}}"
            line.append(text)
        body.append(line)
        labels = (data.row_labels.get(row, row), data.stat_labels.get(stat, stat))
        index.append(tuple(latex_escape(x) for x in labels) if latex else labels)
    headers = [data.column_labels.get(c, c) for c in data.columns]
    if latex:
        headers = [latex_escape(h) for h in headers]
    names = [None, None] if latex else ["row", "statistic"]
    return pd.DataFrame(body, index=pd.MultiIndex.from_tuples(index, names=names), columns=headers)


def to_csv(data: TableData) -> str:
    """CSV text: '#' lines with caption and legend, then the table (read with comment='#')."""
    frame = display_frame(data).reset_index()
    frame.insert(0, "id", [row for row, _ in data.sub_rows()])
    header = f"# {caption(data)}\n# {footnote(data)}\n"
    return header + frame.to_csv(index=False, lineterminator="\n")


def to_latex(data: TableData) -> str:
    """LaTeX table (booktabs, graphicx) through pandas' Styler, legend below the tabular."""
    frame = display_frame(data, latex=True)
    styler = frame.style
    latex = styler.to_latex(
        caption=latex_escape(caption(data)),
        label=f"tab:{data.name}",
        hrules=True,
        column_format="ll" + "r" * len(data.columns),
        position_float="centering",
        multirow_align="naive",
        clines="skip-last;data",
        environment="table*",
    )
    # Styler rules off every row group, the last one included; the bottom rule suffices there.
    latex = latex.replace(f"\\cline{{1-{len(data.columns) + 2}}}\n\\bottomrule", "\\bottomrule")
    # Scaled to the text width so the wide cells (value ± std [CI]) fit a page (graphicx).
    latex = latex.replace("\\begin{tabular}", "\\resizebox{\\linewidth}{!}{%\n\\begin{tabular}", 1)
    note = "\\par\\smallskip\n{\\footnotesize " + latex_escape(footnote(data)) + "}\n"
    return latex.replace("\\end{tabular}\n", "\\end{tabular}}\n" + note, 1)


def markdown_rows(data: TableData) -> list[str]:
    """The table as Markdown pipe rows (header, rule, body); a row's label only on its first
    sub-row, as in the LaTeX."""
    frame = display_frame(data)

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(text.replace("|", "\\|") for text in cells) + " |"

    out = [line(["", "", *frame.columns]), "|" + "---|" * (len(frame.columns) + 2)]
    previous = None
    for (row, stat), values in zip(frame.index, frame.itertuples(index=False), strict=True):
        out.append(line(["" if row == previous else row, stat, *values]))
        previous = row
    return out


def to_markdown(data: TableData) -> str:
    """Markdown: the caption, the pipe table, the legend (what GitHub shows of the table)."""
    return "\n\n".join([caption(data), "\n".join(markdown_rows(data)), footnote(data)]) + "\n"


FORMATS = {"csv": to_csv, "tex": to_latex, "md": to_markdown}  # suffix -> renderer


def write_table(data: TableData, out_dir: Path | str) -> tuple[Path, ...]:
    """Write ``<name>.csv``, ``<name>.tex`` and ``<name>.md`` atomically; returns their paths."""
    paths = tuple(Path(out_dir) / f"{data.name}.{suffix}" for suffix in FORMATS)
    for path, render in zip(paths, FORMATS.values(), strict=True):
        records.atomic_write_text(path, render(data))
    return paths
