"""Control-efficiency and smoothness metrics of Table 3 (docs/metrics.md §4, §5).

TEC, paper Eq. 9 with alpha = beta = 1, kept as its two terms so other weights can be applied:
    work = sum_t sum_i |tau_{i,t} qdot_{M(i),t}| dt,    heat = sum_t sum_i tau_{i,t}^2 dt,
with tau = `data.actuator_force` and M(i) the dof driven by actuator i (`DMCEnv.actuated_dof`).

MSJ, paper Eq. 10:
    J = 1 / ((T - 1) nv) sum_{t=2..T} sum_j ((qacc_{j,t} - qacc_{j,t-1}) / dt)^2.

All sums run over env (control) steps, dt = control timestep. `tec_terms` and
`mean_squared_jerk` take whole traces; `EpisodePhysics` sums the per-agent-step increments that
`DMCEnv` emits, which give the same numbers without keeping the traces.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


def tec_terms(
    actuator_force: np.ndarray, qvel_actuated: np.ndarray, dt: float
) -> tuple[float, float]:
    """The work and heat terms of the total energy consumption of one trajectory.

    Args:
        actuator_force: actuator forces tau at every env step.
        qvel_actuated: velocity of the dof each actuator drives, `qvel[:, actuated_dof]`.
        dt: control timestep in seconds.

    Returns:
        (work, heat): sum |tau * qdot| dt and sum tau^2 dt over steps and actuators.

    Shapes:
        actuator_force (T, nu), qvel_actuated (T, nu) -> two scalars.
    """
    actuator_force = np.asarray(actuator_force, dtype=np.float64)
    qvel_actuated = np.asarray(qvel_actuated, dtype=np.float64)
    if actuator_force.ndim != 2 or actuator_force.shape != qvel_actuated.shape:
        raise ValueError(
            f"need matching (T, nu) arrays, got {actuator_force.shape} and {qvel_actuated.shape}"
        )
    work = np.abs(actuator_force * qvel_actuated).sum() * dt
    heat = np.square(actuator_force).sum() * dt
    return float(work), float(heat)


def mean_squared_jerk(qacc: np.ndarray, dt: float) -> float:
    """Mean squared jerk of one trajectory, jerk taken as the finite difference of qacc.

    Args:
        qacc: generalized accelerations at every env step of the episode, in order.
        dt: control timestep in seconds.

    Returns:
        1 / ((T - 1) nv) * sum over the T - 1 differences and all nv dofs of the squared jerk.

    Shapes:
        qacc (T, nv) with T >= 2 -> scalar.
    """
    qacc = np.asarray(qacc, dtype=np.float64)
    if qacc.ndim != 2 or qacc.shape[0] < 2:
        raise ValueError(f"need qacc of shape (T >= 2, nv), got {qacc.shape}")
    jerk = np.diff(qacc, axis=0) / dt  # (T - 1, nv)
    return float(np.square(jerk).sum() / jerk.size)


class EpisodePhysics:
    """Sums `DMCEnv`'s per-agent-step increments into one episode's TEC terms and MSJ.

    Feed every observation of one env, the reset observation included: an observation with
    `is_first` starts a new episode (its increments are zero).

    Args:
        nv: number of dofs (`DMCEnv.nv`), the `n_dof` of the MSJ normaliser.
    """

    def __init__(self, nv: int) -> None:
        self.nv = nv
        self.clear()

    def clear(self) -> None:
        """Forget the episode so far."""
        self.tec_work = 0.0
        self.tec_heat = 0.0
        self.jerk_sq = 0.0
        self.jerk_count = 0

    def add(self, obs: Mapping[str, Any]) -> None:
        """Add one agent step's increments (keys tec_work, tec_heat, jerk_sq, jerk_count)."""
        if obs["is_first"]:
            self.clear()
        self.tec_work += float(obs["tec_work"])
        self.tec_heat += float(obs["tec_heat"])
        self.jerk_sq += float(obs["jerk_sq"])
        self.jerk_count += int(obs["jerk_count"])

    def result(self) -> dict[str, float]:
        """Episode metrics: tec_work, tec_heat and msj (NaN before two env steps)."""
        msj = self.jerk_sq / (self.jerk_count * self.nv) if self.jerk_count else float("nan")
        return {"tec_work": self.tec_work, "tec_heat": self.tec_heat, "msj": msj}
