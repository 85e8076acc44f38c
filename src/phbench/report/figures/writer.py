"""Every figure of a selection of complete runs, written into one folder; a figure lacking its
inputs is skipped."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from phbench.metrics import control
from phbench.report import catalog
from phbench.report.catalog import PH_METHOD
from phbench.report.figures.alignment import energy_alignment_figure
from phbench.report.figures.curves import curve_panels, learning_curves_figure, stage2_start
from phbench.report.figures.energy_return import energy_and_returns, energy_vs_return_figure
from phbench.report.figures.phase_space import phase_space_figure
from phbench.report.figures.save import save_figure
from phbench.report.selection import ScoreRecord, Selection
from phbench.rundir import score_stats


def _lowest_seed(selection: Selection, method: str, task: str, keys: Sequence[str]):
    for record in selection.runs(method, task):
        if all(k in record.arrays for k in keys):
            return record
    return None


def figures_from_selection(
    selection: Selection,
    out_dir: Path | str,
    methods: Sequence[str],
    tasks: Sequence[str],
    policy_returns: pd.DataFrame | None = None,
) -> list[Path]:
    """Every figure of a selection of complete runs; figures lacking their inputs are skipped.
    `policy_returns`: the random and zero-action returns drawn in the learning curves.

    Writes ``learning_curves``, ``phase_space_<task>`` (R2-Dreamer and PH-Dreamer h^phys and
    PH-Dreamer x, lowest seed with stored states) and ``energy_alignment`` (PH-Dreamer, lowest
    seed with energy traces, one panel per task).

    Returns:
        The paths written.
    """
    protocol = selection.protocol(methods)
    tag = protocol.text() + (
        "" if protocol.reproduction else "\nnot the paper's protocol: not comparable with the paper"
    )
    paths: list[Path] = []
    rows = selection.eval_rows(methods)
    rows = rows[rows["task"].isin(tasks)]
    if len(rows):
        fig = learning_curves_figure(
            rows,
            curve_panels(methods, tasks),
            f"Evaluation return; {tag}",
            policy_returns=policy_returns,
            stage2_frames={t: f for t in tasks if (f := stage2_start(selection, t)) is not None},
        )
        paths += save_figure(fig, out_dir, "learning_curves")
    alignment: dict[str, ScoreRecord] = {}
    for task in tasks:
        panels: dict[str, tuple[ScoreRecord, str]] = {}
        for method, key, space in (
            (control.REFERENCE_METHOD, "deter_phys", "$h^{\\mathrm{phys}}$"),
            (PH_METHOD, "deter_phys", "$h^{\\mathrm{phys}}$"),
            (PH_METHOD, "ph_x", "$x$"),
        ):
            record = _lowest_seed(selection, method, task, [f"{key}_coef"])
            if record is not None:
                panels[f"{catalog.display_name(method)} {space}"] = (record, key)
        if any(key == "deter_phys" for _, key in panels.values()):
            title = f"Phase space (3-D PCA), {catalog.task_label(task)}; {tag}"
            paths += save_figure(phase_space_figure(panels, title), out_dir, f"phase_space_{task}")
        record = _lowest_seed(selection, PH_METHOD, task, score_stats.ENERGY_KEYS)
        if record is not None:
            alignment[f"{catalog.display_name(PH_METHOD)}, {catalog.task_label(task)}"] = record
    if alignment:
        fig = energy_alignment_figure(alignment, f"Energy alignment; {tag}")
        paths += save_figure(fig, out_dir, "energy_alignment")
    for task in tasks:  # energies of different tasks are not comparable: one figure per task
        energy = energy_and_returns(selection, methods, [task])
        if len(energy) >= 3:
            title = f"Energy against return, {catalog.task_label(task)}; {tag}"
            fig = energy_vs_return_figure(energy, methods, title)
            paths += save_figure(fig, out_dir, f"energy_vs_return_{task}")
    return paths
