"""Log Phase Volume (Table 2, docs/metrics.md §3).

``LPV = sum_{i=1..k} log sigma_i`` with ``sigma_i = sqrt(l_i)`` and ``l_1 >= l_2 >= ...`` the
eigenvalues of the sample covariance (ddof 1) of the collected states: the log volume of the
k-dimensional one-sigma ellipsoid of the principal components, up to a constant.

States come from probes.npz along the shared probe trajectories: ``deter_phys``, the
first D/4 deter units (every method), and ``ph_x`` (PH-Dreamer's projected phase space).
Either as ``(E, T, D)`` (E episodes of T agent steps) or as ``(T, D)`` with an optional
``is_first`` (T,) marking episode starts; without ``is_first`` a 2-D array is one episode.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

COMPONENTS = 32  # = N, the dimension of PH-Dreamer's projected phase space (docs/metrics.md §3)
BURN_IN = 10  # agent steps dropped at the start of every episode, from the zero initial state
TASK_GROUPS: dict[str, tuple[str, ...]] = {
    "cheetah_run": ("cheetah_run",),  # (A)
    "walker_domain": ("walker_walk", "walker_run", "walker_stand"),  # (B): mean of the three
    "reacher_easy": ("reacher_easy",),  # (C)
    "hopper_hop": ("hopper_hop",),  # (D)
}
GROUP_LABELS = {
    "cheetah_run": "(A) Cheetah-Run",
    "walker_domain": "(B) Walker (walk, run, stand)",
    "reacher_easy": "(C) Reacher-Easy",
    "hopper_hop": "(D) Hopper-Hop",
}


def phase_states(probes: Mapping[str, np.ndarray], key: str, burn_in: int = BURN_IN) -> np.ndarray:
    """Stack the states of all probe episodes after dropping each episode's burn-in.

    Args:
        probes: Arrays of a probes.npz (``np.load`` result or dict).
        key: ``deter_phys`` or ``ph_x``.
        burn_in: Steps dropped at the start of every episode.

    Shapes:
        probes[key]: (E, T, D), or (T, D) with optional probes["is_first"] (T,) -> (N, D).
    """
    states = np.asarray(probes[key], dtype=np.float64)
    if states.ndim == 3:
        return states[:, burn_in:].reshape(-1, states.shape[-1])
    if states.ndim != 2:
        raise ValueError(f"{key} must be (E, T, D) or (T, D), got shape {states.shape}")
    if "is_first" in probes:
        is_first = np.asarray(probes["is_first"], dtype=bool).reshape(-1)
        if is_first.shape[0] != states.shape[0]:
            raise ValueError(f"is_first {is_first.shape} does not match {key} {states.shape}")
        starts = np.flatnonzero(is_first)
        if starts.size == 0 or starts[0] != 0:
            starts = np.concatenate([[0], starts])
    else:
        starts = np.array([0])
    steps = np.arange(states.shape[0])
    episode_start = starts[np.searchsorted(starts, steps, side="right") - 1]  # (T,)
    step_in_episode = steps - episode_start
    return states[step_in_episode >= burn_in]


def log_phase_volume(states: np.ndarray, components: int = COMPONENTS) -> float:
    """LPV of a cloud of states: sum of the log standard deviations of its top principal axes.

    Args:
        states: Collected states (N, D), N > components, D >= components.
        components: k, the number of principal components kept.

    Raises:
        ValueError: If there are too few states or dimensions, or a kept variance is zero (the
            log volume is then -inf: the states span fewer than k dimensions).
    """
    states = np.asarray(states, dtype=np.float64)
    n, d = states.shape
    if d < components or n <= components:
        raise ValueError(
            f"need more than {components} states of >= {components} dims, got {states.shape}"
        )
    centred = states - states.mean(axis=0)
    # Singular values of the centred data give the covariance eigenvalues without forming the
    # D x D covariance: l_i = s_i^2 / (N - 1).
    singular = np.linalg.svd(centred, compute_uv=False)
    variances = singular[:components] ** 2 / (n - 1)
    if not (variances > 0).all():
        raise ValueError("states span fewer than k dimensions: log phase volume is -inf")
    return float(0.5 * np.log(variances).sum())


def pca_project(states: np.ndarray, components: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Project states on their top principal axes (Figure 2 uses 3).

    Shapes:
        states: (N, D) -> projected (N, components), explained variance ratio (components,).
    """
    states = np.asarray(states, dtype=np.float64)
    centred = states - states.mean(axis=0)
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    ratio = singular**2 / np.sum(singular**2)
    return centred @ vt[:components].T, ratio[:components]


def group_lpv(task_lpv: Mapping[str, float]) -> dict[str, float]:
    """Per-task LPV (already averaged over seeds) -> per Table 2 group; NaN if a member is missing.

    Group (B) is the mean of the three walker tasks; the relative reduction is the same whether
    the group is a sum or a mean.
    """
    out = {}
    for group, tasks in TASK_GROUPS.items():
        values = [task_lpv.get(task, np.nan) for task in tasks]
        out[group] = float(np.mean(values)) if np.isfinite(values).all() else float("nan")
    return out


def reduction(lpv_baseline: float, lpv_method: float) -> tuple[float, float]:
    """Relative reduction and log volume ratio of a method's LPV against the baseline's.

    Returns:
        (Delta S in %, ``100 (LPV_b - LPV_m) / |LPV_b|``; LPV_b - LPV_m in nats).
    """
    nats = lpv_baseline - lpv_method
    return 100.0 * nats / abs(lpv_baseline), nats
