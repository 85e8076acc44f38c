"""Paper Figure 3: the MuJoCo energy against PH-Dreamer's two energy predictions over the final
evaluation episode, with a zoom where the energy varies most."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from phbench.report.selection import ScoreRecord

INSET_STEPS = 60  # Figure 3's zoom: agent steps where the true energy varies most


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
