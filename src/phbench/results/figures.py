"""Figures from run records (seaborn on matplotlib's Agg canvas): learning curves, the 3-D PCA
phase-space plot (paper Figure 2) and the energy-alignment plot (paper Figure 3).

Every figure is written as PNG and PDF under the given folder. Figures are drawn on
`matplotlib.figure.Figure` objects with an Agg canvas, so no GUI backend or pyplot global state is
involved and the module works on headless machines.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path

import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)
import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from phbench.metrics import phase_volume, returns
from phbench.results import records
from phbench.results.aggregate import TASK_LABELS, display_name, run_identity, select_budget
from phbench.results.records import RecordError, RunRecord

INSET_STEPS = 50  # Figure 3's zoom on the end of the episode
CI_BOOTSTRAP = 2000


def save_figure(fig: Figure, out_dir: Path | str, name: str) -> list[Path]:
    """Write `fig` as ``<name>.png`` (150 dpi) and ``<name>.pdf`` atomically."""
    FigureCanvasAgg(fig)
    paths = []
    for ext, kwargs in (("png", {"dpi": 150}), ("pdf", {"metadata": {"CreationDate": None}})):
        buffer = io.BytesIO()
        fig.savefig(buffer, format=ext, bbox_inches="tight", **kwargs)
        path = Path(out_dir) / f"{name}.{ext}"
        records.atomic_write_bytes(path, buffer.getvalue())
        paths.append(path)
    return paths


def learning_curves_figure(
    eval_rows: pd.DataFrame,
    labels: Mapping[str, str],
    tasks: Sequence[str],
    title: str,
    grid_points: int = 101,
    seed: int = 0,
) -> Figure:
    """Evaluation return vs env frames per task: mean over seeds with a 95% bootstrap CI band.

    Each run's curve is interpolated onto a common grid from 0 to the largest env frame reached
    (`phbench.metrics.returns.learning_curves`), so seeds evaluated at different frames average;
    the band resamples seeds (`phbench.metrics.returns.curve_bands`).

    Args:
        eval_rows: eval.csv rows of the runs to plot.
        labels: Method id -> legend text.
        tasks: One panel per task, in order.
        title: Figure title (should name the budget).
        grid_points: Points of the common env-frame grid.
        seed: Seed of the bootstrap, for reproducible bands.
    """
    max_frames = int(eval_rows["env_frames"].max()) if len(eval_rows) else 0
    curves = returns.learning_curves(eval_rows, returns.frame_grid(max_frames, grid_points))
    bands = returns.curve_bands(curves, reps=CI_BOOTSTRAP, random_state=seed)
    columns = min(3, max(1, len(tasks)))
    rows = -(-len(tasks) // columns)
    fig = Figure(figsize=(4.2 * columns, 3.2 * rows), layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    methods = list(dict.fromkeys(eval_rows["method"]))
    colours = dict(zip(methods, sns.color_palette("deep", len(methods)), strict=True))
    for ax, task in zip(axes, tasks, strict=False):
        part = bands[bands["task"] == task]
        if part.empty:
            ax.text(0.5, 0.5, "no runs", ha="center", va="center", transform=ax.transAxes)
        for method in methods:
            band = part[part["method"] == method]
            if band.empty:
                continue
            ax.plot(
                band["env_frames"],
                band["mean"],
                color=colours[method],
                label=labels.get(method, method),
                linewidth=1.2,
            )
            ax.fill_between(
                band["env_frames"],
                band["low"],
                band["high"],
                color=colours[method],
                alpha=0.2,
                linewidth=0,
            )
        ax.set_title(TASK_LABELS.get(task, task))
        ax.set_xlabel("env frames")
        ax.set_ylabel("evaluation return")
    handles, names = [], []
    for ax in axes:
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            if name not in names:
                handles.append(handle)
                names.append(name)
    if handles:
        fig.legend(handles, names, loc="outside lower center", ncols=min(len(names), 4))
    for ax in axes[len(tasks) :]:
        ax.set_visible(False)
    fig.suptitle(title)
    return fig


def phase_space_figure(states: Mapping[str, np.ndarray], title: str) -> Figure:
    """3-D PCA trajectories of latent states, one panel per model/space (Figure 2).

    Args:
        states: Panel title -> states along the shared probe trajectories (N, D), burn-in
            already dropped (`phbench.metrics.phase_volume.phase_states`).
        title: Figure title.
    """
    fig = Figure(figsize=(4.5 * len(states), 4.2), layout="constrained")
    for i, (label, cloud) in enumerate(states.items()):
        ax = fig.add_subplot(1, len(states), i + 1, projection="3d")
        projected, ratio = phase_volume.pca_project(cloud, 3)
        # Points, not a line: episodes are concatenated and a line would join their ends.
        colours = np.linspace(0.0, 1.0, len(projected))
        ax.scatter(*projected.T, c=colours, cmap="viridis", s=2)
        ax.set_title(f"{label}\n(PC1-3: {100 * ratio.sum():.0f}% of variance)")
        ax.set_xlabel("PC1")
        ax.set_ylabel("PC2")
        ax.set_zlabel("PC3")
    fig.suptitle(title)
    return fig


def energy_alignment_figure(episodes: Mapping[str, Mapping[str, np.ndarray]], title: str) -> Figure:
    """MuJoCo energy vs PH-Dreamer's predictions, one panel per task, with an end-of-episode inset.

    The post-action prediction made at step t is drawn at t + 1, where its target lies.

    Args:
        episodes: Task -> probes with energy_true, energy_pred_current, energy_pred_next (T,) J.
        title: Figure title.
    """
    columns = min(3, max(1, len(episodes)))
    rows = -(-len(episodes) // columns)
    fig = Figure(figsize=(4.6 * columns, 3.4 * rows), layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    palette = sns.color_palette("deep", 3)
    for ax, (task, probes) in zip(axes, episodes.items(), strict=False):
        true = np.asarray(probes["energy_true"], dtype=np.float64)
        steps = np.arange(len(true))
        lines = (
            (steps, true, "MuJoCo energy", palette[0], "-"),
            (
                steps,
                np.asarray(probes["energy_pred_current"], dtype=np.float64),
                "predicted (current)",
                palette[1],
                "--",
            ),
            (
                steps + 1,
                np.asarray(probes["energy_pred_next"], dtype=np.float64),
                "predicted (post-action)",
                palette[2],
                ":",
            ),
        )
        inset = ax.inset_axes([0.58, 0.58, 0.4, 0.38])
        for x, y, label, colour, style in lines:
            ax.plot(x, y, style, color=colour, label=label, linewidth=1.0)
            tail = x >= len(true) - INSET_STEPS
            inset.plot(x[tail], y[tail], style, color=colour, linewidth=1.0)
        inset.set_title(f"last {INSET_STEPS} steps", fontsize=7)
        inset.tick_params(labelsize=6)
        ax.set_title(TASK_LABELS.get(task, task))
        ax.set_xlabel("agent step")
        ax.set_ylabel("energy (J)")
        if ax is axes[0]:
            ax.legend(fontsize=7, loc="lower left")
    for ax in axes[len(episodes) :]:
        ax.set_visible(False)
    fig.suptitle(title)
    return fig


def _first_seed(runs: Sequence[RunRecord], method: str, task: str) -> RunRecord | None:
    chosen = [r for r in runs if run_identity(r)[:2] == (method, task) and r.probes is not None]
    return min(chosen, key=lambda r: run_identity(r)[2]) if chosen else None


def _load_probes(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path) as probes:
            return {key: probes[key] for key in probes.files}
    except (OSError, ValueError, EOFError) as error:
        raise RecordError(path, f"unreadable probes ({error})") from error


def figures_from_runs(
    runs: Sequence[RunRecord],
    out_dir: Path | str,
    tasks: Sequence[str],
    budget: str | None = None,
) -> list[Path]:
    """All figures for the runs of one budget; figures lacking their inputs are skipped.

    Writes ``learning_curves``, ``phase_space_<task>`` (R2-Dreamer and PH-Dreamer h^phys and
    PH-Dreamer x, lowest seed with probes) and ``energy_alignment`` (PH-Dreamer, lowest seed).

    Returns:
        The paths written.
    """
    chosen, budget = select_budget(runs, budget)
    paths: list[Path] = []
    tag = f"budget '{budget}'" + (
        "" if budget == "paper" else " (pipeline check, not a reproduction)"
    )
    if chosen:
        eval_rows = pd.concat([r.eval for r in chosen], ignore_index=True)
        methods = list(dict.fromkeys(eval_rows["method"]))
        labels = {m: display_name(m, chosen) for m in methods}
        fig = learning_curves_figure(eval_rows, labels, tasks, f"Evaluation return, {tag}")
        paths += save_figure(fig, out_dir, "learning_curves")
    alignment: dict[str, dict[str, np.ndarray]] = {}
    for task in tasks:
        panels: dict[str, np.ndarray] = {}
        for method, key, suffix in (
            ("r2dreamer", "deter_phys", "h^phys"),
            ("ph_dreamer", "deter_phys", "h^phys"),
            ("ph_dreamer", "ph_x", "x"),
        ):
            run = _first_seed(chosen, method, task)
            if run is None:
                continue
            probes = _load_probes(run.probes)
            # Figure 2 feeds both models one shared input trajectory when it has been built.
            states = _load_probes(run.phase_probes) if run.phase_probes is not None else probes
            if key in states:
                panels[f"{display_name(method, chosen)} {suffix}"] = phase_volume.phase_states(
                    states, key
                )
            if method == "ph_dreamer" and key == "ph_x" and "energy_true" in probes:
                alignment[task] = probes
        if panels:
            title = f"Phase space (3-D PCA), {TASK_LABELS.get(task, task)}, {tag}"
            paths += save_figure(phase_space_figure(panels, title), out_dir, f"phase_space_{task}")
    if alignment:
        fig = energy_alignment_figure(alignment, f"Energy alignment (PH-Dreamer), {tag}")
        paths += save_figure(fig, out_dir, "energy_alignment")
    return paths
