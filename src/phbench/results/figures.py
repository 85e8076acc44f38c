"""Figures from compact scores (matplotlib's Agg canvas): learning curves, the 3-D PCA phase
space (paper Figure 2) and the energy alignment (paper Figure 3).

Every figure is written as PNG and PDF. Figures are drawn on `matplotlib.figure.Figure` objects
with an Agg canvas, so no GUI backend or pyplot state is involved (headless machines). A method
has one colour in every figure (`catalog.method_colour`), and methods appear in the
experiment's order.
"""

from __future__ import annotations

import io
import itertools
from collections.abc import Mapping, Sequence
from pathlib import Path

import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)
import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from phbench.metrics import control, returns
from phbench.results import catalog
from phbench.results.baselines import POLICIES, returns_of
from phbench.results.catalog import PH_METHOD
from phbench.results.selection import ScoreRecord, Selection
from phbench.rundir import records, scores

INSET_STEPS = 60  # Figure 3's zoom: agent steps where the true energy varies most
PHASE_MODELS = (control.REFERENCE_METHOD, PH_METHOD)
TIME_CMAP = "viridis"
# Dash patterns of the baseline policies' horizontal lines, in baselines.POLICIES' order (cycled
# if it grows); "-." is kept for the stage-2 marker.
BASELINE_LINESTYLES = ("--", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)))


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


# -- learning curves ----------------------------------------------------------------------------


def _band_label(kinds: set[str]) -> str:
    """What a learning-curve band is, from `returns.curve_bands`' kinds."""
    labels = {
        "t": "95% t CI of the mean (fewer than 5 seeds)",
        "bootstrap": "95% bootstrap CI of the mean (seeds resampled)",
    }
    return "; ".join(labels[k] for k in sorted(kinds)) or labels["t"]


def learning_curves_figure(
    eval_rows: pd.DataFrame,
    panels: Sequence[tuple[str, str, Sequence[str]]],
    title: str,
    grid_points: int = 101,
    seed: int = 0,
    baselines: pd.DataFrame | None = None,
    stage2_frames: Mapping[str, float] | None = None,
) -> Figure:
    """Evaluation return vs env frames: mean over seeds with a 95% band over seeds.

    Each run's curve is interpolated onto a common grid from 0 to the largest env frame reached
    (`returns.learning_curves`); the band is a t interval below 5 seeds, else a bootstrap over
    whole seeds (`returns.curve_bands`). The
    legend gives each method's seed count and says what the line and the band are. Gray
    horizontal lines: the mean returns of the random and zero-action policies on the panel's
    task; a dotted vertical line: where PH-Dreamer's stage 2 begins, in panels that show it.

    Args:
        eval_rows: Evaluation rows of the runs to plot.
        panels: (panel title, task, methods in legend order) per panel.
        title: Figure title (says what was run).
        grid_points: Points of the common env-frame grid.
        seed: Seed of the bootstrap, for reproducible bands.
        baselines: `phbench.results.baselines` rows (task, policy, episode, return).
        stage2_frames: per task, the env frame at which PH-Dreamer's stage 2 begins.
    """
    max_frames = int(eval_rows["env_frames"].max()) if len(eval_rows) else 0
    curves = returns.learning_curves(eval_rows, returns.frame_grid(max_frames, grid_points))
    bands = returns.curve_bands(curves, random_state=seed)
    columns = min(3, max(1, len(panels)))
    rows = -(-len(panels) // columns)
    fig = Figure(figsize=(max(4.6 * columns, 7.5), 3.6 * rows + 1.2), layout="constrained")
    tasks = {task for _, task, _ in panels}
    # One y axis only for panels of one task (returns of different tasks differ in scale).
    axes = fig.subplots(rows, columns, squeeze=False, sharey=len(tasks) == 1).ravel()
    counts = eval_rows[eval_rows["task"].isin(tasks)].groupby(["method", "task"])["seed"].nunique()
    handles: dict[str, object] = {}
    policies = POLICIES if baselines is not None else ()  # horizontal lines on every panel
    for ax, (name, task, methods) in zip(axes, panels, strict=False):
        part = bands[bands["task"] == task]
        if part.empty:
            ax.text(0.5, 0.5, "no runs", ha="center", va="center", transform=ax.transAxes)
        for method in methods:
            band = part[part["method"] == method]
            if band.empty:
                continue
            colour = catalog.method_colour(method)
            n = sorted(set(counts[method].to_numpy())) if method in counts else [0]
            seeds = f"{n[0]}" if len(n) == 1 else f"{n[0]}-{n[-1]}"
            label = f"{catalog.display_name(method)} ({seeds} seed{'' if seeds == '1' else 's'})"
            (line,) = ax.plot(band["env_frames"], band["mean"], color=colour, linewidth=1.4)
            ax.fill_between(
                band["env_frames"], band["low"], band["high"], color=colour, alpha=0.15, lw=0
            )
            handles.setdefault(label, line)
        for policy, style in zip(policies, itertools.cycle(BASELINE_LINESTYLES)):
            values = returns_of(baselines, task, policy)
            if values.size:
                line = ax.axhline(values.mean(), color="0.4", ls=style, lw=1.0)
                handles.setdefault(f"{policy} policy (mean of {values.size} episodes)", line)
        stage2 = (stage2_frames or {}).get(task)
        if stage2 is not None and any(_is_ph(m) for m in methods):
            line = ax.axvline(stage2, color="0.55", ls="-.", lw=1.0)
            handles.setdefault("PH-Dreamer's stage 2 begins", line)
        ax.set_title(name)
        ax.set_xlabel("env frames")
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
    for ax in axes[len(panels) :]:
        ax.set_visible(False)
    if handles:
        fig.legend(
            list(handles.values()),
            list(handles),
            loc="outside lower center",
            ncols=min(len(handles), 3),
            fontsize=8,
            title="line: mean over seeds; band: " + _band_label(set(bands["band"])),
            title_fontsize=8,
        )
    fig.suptitle(title, fontsize=10)
    return fig


def _is_ph(method: str) -> bool:
    return method == PH_METHOD or catalog.is_variant_of(method, PH_METHOD)


def stage2_start(selection: Selection, task: str) -> float | None:
    """Env frame where PH-Dreamer's stage 2 begins on `task` (its lowest seed's config)."""
    for record in selection.cell(PH_METHOD, task):
        config = record.score.get("config", {})
        fraction = config.get("method", {}).get("stage2_fraction")
        if fraction is not None:
            return float(fraction) * float(config["budget"]["env_frames"])
    return None


def curve_panels(methods: Sequence[str], tasks: Sequence[str]) -> list[tuple[str, str, list[str]]]:
    """One panel per task; with a single task and PH-Dreamer variants among the methods, two:
    the comparison methods, and PH-Dreamer's variants (both with R2-Dreamer and PH-Dreamer)."""
    anchors = [m for m in (control.REFERENCE_METHOD, PH_METHOD) if m in methods]
    variants = [m for m in methods if m != PH_METHOD and catalog.is_variant_of(m, PH_METHOD)]
    if len(tasks) != 1 or not variants:
        return [(catalog.task_label(t), t, list(methods)) for t in tasks]
    task = tasks[0]
    others = [m for m in methods if m not in variants]
    return [
        (f"{catalog.task_label(task)}: comparison methods", task, others),
        (
            f"{catalog.task_label(task)}: PH-Dreamer variants",
            task,
            anchors[:1] + variants + anchors[1:],
        ),
    ]


# -- Figure 2 -----------------------------------------------------------------------------------


def shared_basis(
    clouds: Sequence[np.ndarray], components: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """One PCA basis for several state clouds of equal width: mean (D,) and axes (k, D) of
    their union, so every cloud is drawn in the same coordinates."""
    union = np.concatenate([np.asarray(c, dtype=np.float64) for c in clouds])
    mean = union.mean(axis=0)
    _, _, vt = np.linalg.svd(union - mean, full_matrices=False)
    return mean, vt[:components]


def project_panels(panels: Mapping[str, tuple[ScoreRecord, str]]):
    """3-D coordinates of every panel of Figure 2.

    The h^phys panels (key ``deter_phys``) of equal width share one PCA basis fitted on their
    states together, and one set of axis limits; any other panel has its own basis and limits.

    Returns:
        (projected, bases, limits): label -> (N, 3) points; label -> (mean (D,), axes (3, D));
        label -> (low (3,), high (3,)).
    """
    states = {
        label: scores.stored_states(record.arrays, key) for label, (record, key) in panels.items()
    }
    shared = [label for label, (_, key) in panels.items() if key == "deter_phys"]
    bases = {}
    if shared and len({states[label].shape[1] for label in shared}) == 1:
        basis = shared_basis([states[label] for label in shared])
        bases |= dict.fromkeys(shared, basis)
    for label in states:
        bases.setdefault(label, shared_basis([states[label]]))
    projected = {label: (s - bases[label][0]) @ bases[label][1].T for label, s in states.items()}
    limits = {}
    for label in projected:
        group = [other for other in projected if bases[other] is bases[label]]
        stacked = np.concatenate([projected[other] for other in group])
        limits[label] = (stacked.min(axis=0), stacked.max(axis=0))
    return projected, bases, limits


def _lpv_text(record: ScoreRecord, key: str) -> str:
    source = record.score.get("phase_source", "own")
    entry = (record.score["lpv"].get(source) or {}).get(key)
    if not entry or entry["value"] is None:
        return "LPV: n/a"
    return f"LPV = {entry['value']:.2f} (k = {entry['components']})"


def phase_space_figure(panels: Mapping[str, tuple[ScoreRecord, str]], title: str) -> Figure:
    """3-D PCA trajectories of latent states, one panel per (run, state space) (Figure 2).

    The h^phys panels share one PCA basis (fitted on their states together) and one set of axis
    limits, so their extents compare by eye; a panel of another width (PH-Dreamer's x) gets its
    own basis, said in its title. Colour is the step along the trajectories (colour bar); each
    panel prints its run's LPV.

    Args:
        panels: Panel title -> (run, "deter_phys" or "ph_x").
        title: Figure title.
    """
    projected, bases, limits = project_panels(panels)
    shared = [label for label, (_, key) in panels.items() if key == "deter_phys"]
    fig = Figure(figsize=(4.6 * len(panels) + 0.8, 4.8), layout="constrained")
    steps = max(len(s) for s in projected.values())
    norm = Normalize(0, steps - 1)
    cmap = colormaps[TIME_CMAP]
    for i, (label, (record, key)) in enumerate(panels.items()):
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        points = projected[label]
        # Points, not a line: trajectories are concatenated episodes; a line would join them.
        ax.scatter(*points.T, c=np.arange(len(points)), cmap=cmap, norm=norm, s=2, linewidths=0)
        low, high = limits[label]
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_zlim(low[2], high[2])
        together = label in shared and bases[label] is bases[shared[0]] and len(shared) > 1
        basis_note = (
            "basis shared with " + ", ".join(o.split(" ")[0] for o in shared if o != label)
            if together
            else "own basis"
        )
        ax.set_title(f"{label}\n{record.name.split('/')[-1]}, PCA {basis_note}", fontsize=9)
        ax.text2D(0.02, 0.95, _lpv_text(record, key), transform=ax.transAxes, fontsize=8)
        ax.set_xlabel("PC1", fontsize=8)
        ax.set_ylabel("PC2", fontsize=8)
        ax.set_zlabel("PC3", fontsize=8)
        ax.tick_params(labelsize=6)
        ax.set_box_aspect(None, zoom=0.85)  # room for the z label inside the panel
    bar = fig.colorbar(
        ScalarMappable(norm=norm, cmap=cmap), ax=fig.axes, shrink=0.6, pad=0.02, location="right"
    )
    sources = {record.score.get("phase_source", "own") for record, _ in panels.values()}
    bar.set_label(
        "agent step along the shared probe trajectories"
        if sources == {"shared"}
        else "agent step along the final evaluation episode"
    )
    fig.suptitle(title, fontsize=10)
    return fig


# -- Figure 3 -----------------------------------------------------------------------------------


def zoom_window(energy: np.ndarray, steps: int = INSET_STEPS) -> tuple[int, int]:
    """The `steps`-long window (first, last step) where the true energy varies most (largest
    range; the earliest on ties), so the zoom shows dynamics rather than a resting body."""
    values = np.asarray(energy, dtype=np.float64)
    if len(values) <= steps:
        return 0, max(len(values) - 1, 1)
    windows = np.lib.stride_tricks.sliding_window_view(np.nan_to_num(values), steps + 1)
    start = int(np.argmax(windows.max(axis=1) - windows.min(axis=1)))
    return start, start + steps


def energy_alignment_figure(panels: Mapping[str, ScoreRecord], title: str) -> Figure:
    """MuJoCo energy vs PH-Dreamer's predictions: per run, the whole final evaluation episode
    and, beside it, a zoom on the `INSET_STEPS` steps where the energy varies most, with its
    own y-range.

    The post-action prediction made at step t is drawn at t + 1, where its target lies. Each
    run's panel prints Pearson r and NRMSE of both predictions (docs/metrics.md §7).

    Args:
        panels: Panel title -> run with energy arrays in its compact probes.
        title: Figure title.
    """
    fig = Figure(figsize=(10.0, 3.2 * len(panels) + 0.9), layout="constrained")
    grid = fig.add_gridspec(len(panels), 2, width_ratios=[3.0, 1.4])
    styles = {
        "true": dict(color="#000000", linestyle="-", linewidth=1.2, label="MuJoCo energy E_t"),
        "current": dict(
            color="#0072B2",
            linestyle="--",
            linewidth=1.2,
            zorder=3,  # above the post-action dots, which often lie on it
            label="predicted, current state H_t",
        ),
        "next": dict(
            color="#D55E00",
            linestyle="none",
            marker=".",
            markersize=2.5,
            label="predicted, post-action (drawn at t+1)",
        ),
    }
    first = None
    for row, (label, record) in enumerate(panels.items()):
        ax, zoom = fig.add_subplot(grid[row, 0]), fig.add_subplot(grid[row, 1])
        first = first or ax
        arrays = record.arrays
        true = np.asarray(arrays["energy_true"], dtype=np.float64)
        steps = np.arange(len(true))
        series = {
            "true": (steps, true),
            "current": (steps, np.asarray(arrays["energy_pred_current"], dtype=np.float64)),
            "next": (steps + 1, np.asarray(arrays["energy_pred_next"], dtype=np.float64)),
        }
        window = zoom_window(true)
        shown = []
        for name, (x, y) in series.items():
            ax.plot(x, y, **styles[name])
            keep = (x >= window[0]) & (x <= window[1])
            zoom.plot(x[keep], y[keep], **{k: v for k, v in styles[name].items() if k != "label"})
            shown.append(y[keep][np.isfinite(y[keep])])
        values = np.concatenate(shown)
        if values.size:
            pad = 0.08 * max(values.max() - values.min(), 1e-9)
            zoom.set_ylim(values.min() - pad, values.max() + pad)
        zoom.set_xlim(*window)
        ax.axvspan(*window, color="0.85", zorder=0)
        zoom.set_title(f"zoom: steps {window[0]}-{window[1]} (grey band)", fontsize=8)
        zoom.set_xlabel("agent step")
        zoom.tick_params(labelsize=7)
        metrics = record.score.get("alignment") or {}
        text = (
            f"current: r = {_num(metrics.get('r_current'))}, NRMSE = "
            f"{_num(metrics.get('nrmse_current'))}; post-action: r = "
            f"{_num(metrics.get('r_next'))}, NRMSE = {_num(metrics.get('nrmse_next'))}"
        )
        # In the title, not over the curves: the numbers must not hide the data.
        ax.set_title(f"{label} ({record.name.split('/')[-1]})\n{text}", fontsize=9)
        ax.set_xlabel("agent step (final evaluation episode)")
        ax.set_ylabel("energy (J)")
    handles, names = first.get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncols=3, fontsize=8, markerscale=4)
    fig.suptitle(title, fontsize=10)
    return fig


def _num(value) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.3f}"


# -- all figures of a selection -----------------------------------------------------------------


def _lowest_seed(selection: Selection, method: str, task: str, keys: Sequence[str]):
    for record in selection.cell(method, task):
        if all(k in record.arrays for k in keys):
            return record
    return None


def figures_from_selection(
    selection: Selection,
    out_dir: Path | str,
    methods: Sequence[str],
    tasks: Sequence[str],
    baselines: pd.DataFrame | None = None,
) -> list[Path]:
    """Every figure of a selection of complete runs; figures lacking their inputs are skipped.
    `baselines`: the random and zero-action returns drawn in the learning curves.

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
            baselines=baselines,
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
        record = _lowest_seed(selection, PH_METHOD, task, scores.ENERGY_KEYS)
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


def energy_and_returns(
    selection: Selection, methods: Sequence[str], tasks: Sequence[str]
) -> pd.DataFrame:
    """Per run: final return, TEC work, TEC (work + heat) and MSJ of the final evaluation."""
    rows = selection.eval_rows(methods)
    rows = rows[rows["task"].isin(tasks)]
    if rows.empty:
        return pd.DataFrame(columns=["method", "task", "seed", "return", "tec", "msj"])
    last = rows.groupby(["method", "task", "seed"])["env_frames"].transform("max")
    final = rows[rows["env_frames"] == last].assign(tec=lambda f: f["tec_work"] + f["tec_heat"])
    keys = ["method", "task", "seed"]
    return final.groupby(keys)[["return", "tec_work", "tec", "msj"]].mean().reset_index()


def energy_correlations(energy: pd.DataFrame) -> dict[str, float]:
    """Pearson r over runs: TEC work with MSJ, and TEC and MSJ with the final return."""
    finite = energy.dropna(subset=["return", "tec_work", "tec", "msj"])
    if len(finite) < 3:
        return {}
    r = finite[["return", "tec_work", "tec", "msj"]].corr()
    return {
        "tec_work_msj": float(r.loc["tec_work", "msj"]),
        "tec_return": float(r.loc["tec", "return"]),
        "msj_return": float(r.loc["msj", "return"]),
    }


def energy_vs_return_figure(energy: pd.DataFrame, methods: Sequence[str], title: str) -> Figure:
    """TEC and MSJ of every run's final evaluation against its return, one colour per method,
    so a reader sees whether low energy is efficiency or inactivity; the title gives the
    correlations over the runs (`energy_correlations`)."""
    fig = Figure(figsize=(10.0, 4.2), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, column, label in ((axes[0], "tec", "TEC (work + heat)"), (axes[1], "msj", "MSJ")):
        for method in methods:
            part = energy[energy["method"] == method]
            if len(part):
                ax.scatter(
                    part["return"],
                    part[column],
                    s=22,
                    color=catalog.method_colour(method),
                    label=catalog.display_name(method),
                )
        ax.set_xlabel("final return (mean over the final evaluation's episodes)")
        ax.set_ylabel(label)
    r = energy_correlations(energy)
    detail = (
        f"Pearson r over {len(energy)} runs: TEC work-MSJ {r['tec_work_msj']:.2f}, TEC-return "
        f"{r['tec_return']:.2f}, MSJ-return {r['msj_return']:.2f}"
        if r
        else ""
    )
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 5), fontsize=8)
    fig.suptitle(f"{title}\n{detail}", fontsize=9)
    return fig
