"""What a compact score computes from a run's arrays: the LPV of each state cloud, window
statistics that pool over seeds, and the low-rank states kept for Figure 2."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from phbench.metrics import phase_volume

MAX_STATES = 1000  # phase-space states kept for Figure 2 (after burn-in, in trajectory order)
STORED_COMPONENTS = 64  # rank of the stored factorisation (exact for h^phys of <= 64 units)
# PH-Dreamer's energy traces, kept for Figure 3
ENERGY_KEYS = ("energy_true", "energy_pred_current", "energy_pred_next")
PHASE_KEYS = ("deter_phys", "ph_x")  # state spaces with an LPV and stored states
MIN_LPV_COMPONENTS = 2


def lpv_components(states: np.ndarray) -> int:
    """Components of the LPV of a state cloud (N, D): `phase_volume.COMPONENTS`, or fewer
    when the latent has fewer dims or the cloud fewer than COMPONENTS + 1 states."""
    n, d = states.shape
    return min(phase_volume.COMPONENTS, d, n - 1)


def lpv_entry(states: np.ndarray) -> dict[str, Any]:
    """LPV of one state cloud with the components used, or the reason it cannot be computed."""
    k = lpv_components(states)
    entry: dict[str, Any] = {"states": int(states.shape[0]), "dims": int(states.shape[1])}
    if k < MIN_LPV_COMPONENTS:
        return entry | {"value": None, "components": k, "error": f"{k} component(s) (< 2)"}
    try:
        value = phase_volume.log_phase_volume(states, k)
    except ValueError as error:
        return entry | {"value": None, "components": k, "error": str(error)}
    return entry | {"value": value, "components": k, "error": None}


def window_stats(values: np.ndarray) -> dict[str, float | int]:
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.size == 0:
        return {"n": 0, "mean": None, "m2": None}
    mean = float(values.mean())
    return {"n": int(values.size), "mean": mean, "m2": float(((values - mean) ** 2).sum())}


def pooled(stats: Iterable[Mapping[str, Any]]) -> tuple[float, float, int]:
    """Mean and std (ddof 1) of the values behind several `window_stats`, pooled: the same
    numbers as `imagination.pooled_mean_std` on the concatenated values."""
    parts = [s for s in stats if s and s["n"]]
    n = sum(int(s["n"]) for s in parts)
    if n == 0:
        return math.nan, math.nan, 0
    mean = sum(s["n"] * s["mean"] for s in parts) / n
    m2 = sum(s["m2"] + s["n"] * (s["mean"] - mean) ** 2 for s in parts)
    return float(mean), float(math.sqrt(m2 / (n - 1))) if n > 1 else math.nan, n


def factorise(states: np.ndarray) -> dict[str, np.ndarray]:
    """Top axes of the first MAX_STATES states: mean (D,), basis (k, D), coefficients (N, k)."""
    states = np.asarray(states, dtype=np.float64)[:MAX_STATES]
    mean = states.mean(axis=0)
    _, singular, vt = np.linalg.svd(states - mean, full_matrices=False)
    k = min(STORED_COMPONENTS, vt.shape[0])
    coef = (states - mean) @ vt[:k].T
    return {
        "mean": mean.astype(np.float32),
        "basis": vt[:k].astype(np.float16),
        "coef": coef.astype(np.float16),
        "kept": np.float32((singular[:k] ** 2).sum() / max((singular**2).sum(), 1e-300)),
    }


def stored_states(arrays: Mapping[str, np.ndarray], key: str) -> np.ndarray | None:
    """The phase-space states of `key` rebuilt from a compact probes.npz (N, D), or None."""
    if f"{key}_coef" not in arrays:
        return None
    coef = np.asarray(arrays[f"{key}_coef"], dtype=np.float64)
    basis = np.asarray(arrays[f"{key}_basis"], dtype=np.float64)
    return np.asarray(arrays[f"{key}_mean"], dtype=np.float64) + coef @ basis
