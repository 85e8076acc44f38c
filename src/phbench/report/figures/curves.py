"""Learning curves: evaluation return against env frames, mean and 95% band over seeds, with
the baseline policies' returns and where PH-Dreamer's stage 2 begins."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

import pandas as pd
from matplotlib.figure import Figure

from phbench.metrics import control, returns
from phbench.report import catalog
from phbench.report.catalog import PH_METHOD
from phbench.report.selection import Selection
from phbench.report.trivial_policies import POLICIES, returns_of

# Dash patterns of the trivial policies' horizontal lines, in trivial_policies.POLICIES' order
# (cycled if it grows); "-." is kept for the stage-2 marker.
BASELINE_LINESTYLES = ("--", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)))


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
    policy_returns: pd.DataFrame | None = None,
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
        policy_returns: `phbench.report.trivial_policies` rows (task, policy, episode, return).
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
    policies = POLICIES if policy_returns is not None else ()  # horizontal lines on every panel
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
            values = returns_of(policy_returns, task, policy)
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
    for record in selection.runs(PH_METHOD, task):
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
