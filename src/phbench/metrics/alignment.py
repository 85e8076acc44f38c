"""Energy alignment numbers of Figure 3 (docs/metrics.md §7): Pearson r and NRMSE.

probes.npz of PH-Dreamer holds, along one final-evaluation episode at agent-step rate (joules,
NaN where the q-history is too short): ``energy_true`` E_t (MuJoCo potential + kinetic),
``energy_pred_current`` H_t, and ``energy_pred_next`` Hhat_{t+1}, the post-action prediction
made at step t. So ``energy_pred_next[t]`` is compared with ``energy_true[t + 1]``::

    index t:             0     1     2    ...  T-1
    energy_true:         E_0   E_1   E_2       E_{T-1}
    energy_pred_current: H_0   H_1   H_2       H_{T-1}     <-> E_t
    energy_pred_next:    ^H_1  ^H_2  ^H_3      ^H_T        <-> E_{t+1} (last one has no target)
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


def _valid(true: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    true = np.asarray(true, dtype=np.float64).reshape(-1)
    pred = np.asarray(pred, dtype=np.float64).reshape(-1)
    if true.shape != pred.shape:
        raise ValueError(f"shapes differ: {true.shape} vs {pred.shape}")
    keep = np.isfinite(true) & np.isfinite(pred)
    return true[keep], pred[keep]


def pearson_r(true: np.ndarray, pred: np.ndarray) -> float:
    """Pearson correlation over the steps where both are finite (NaN if undefined).

    Shapes:
        true, pred: (T,).
    """
    true, pred = _valid(true, pred)
    if true.size < 2 or true.std() == 0 or pred.std() == 0:
        return float("nan")
    return float(np.corrcoef(true, pred)[0, 1])


def nrmse(true: np.ndarray, pred: np.ndarray) -> float:
    """RMSE / std(E) over the steps where both are finite (population std of the true energy).

    Shapes:
        true, pred: (T,).
    """
    true, pred = _valid(true, pred)
    if true.size == 0 or true.std() == 0:
        return float("nan")
    return float(np.sqrt(np.mean((pred - true) ** 2)) / true.std())


def alignment_metrics(probes: Mapping[str, np.ndarray]) -> dict[str, float]:
    """r and NRMSE of the current-state and post-action energy predictions of one episode.

    Returns:
        Keys r_current, nrmse_current, r_next, nrmse_next.
    """
    true = np.asarray(probes["energy_true"], dtype=np.float64)
    current = np.asarray(probes["energy_pred_current"], dtype=np.float64)
    following = np.asarray(probes["energy_pred_next"], dtype=np.float64)
    return {
        "r_current": pearson_r(true, current),
        "nrmse_current": nrmse(true, current),
        "r_next": pearson_r(true[1:], following[:-1]),
        "nrmse_next": nrmse(true[1:], following[:-1]),
    }
