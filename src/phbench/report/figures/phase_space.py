"""Paper Figure 2: 3-D PCA trajectories of latent states, the h^phys panels in one shared basis
so their extents compare by eye."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)
import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from phbench.report.selection import ScoreRecord
from phbench.rundir import score_stats

TIME_CMAP = "viridis"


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
        label: score_stats.stored_states(record.arrays, key)
        for label, (record, key) in panels.items()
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
