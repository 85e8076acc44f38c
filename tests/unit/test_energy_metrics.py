"""TEC and MSJ (docs/metrics.md §4, §5) on hand-computed arrays."""

from __future__ import annotations

import numpy as np
import pytest

from phbench.metrics.energy import EpisodePhysics, mean_squared_jerk, tec_terms


def test_tec_terms_hand_computed() -> None:
    force = np.array([[1.0, -0.5], [0.0, 2.0]])
    qvel = np.array([[2.0, 4.0], [3.0, -1.0]])
    work, heat = tec_terms(force, qvel, dt=0.1)
    assert work == pytest.approx((2.0 + 2.0 + 0.0 + 2.0) * 0.1)
    assert heat == pytest.approx((1.0 + 0.25 + 0.0 + 4.0) * 0.1)


def test_tec_work_ignores_the_sign_of_power() -> None:
    rng = np.random.default_rng(0)
    force, qvel = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    assert tec_terms(force, qvel, 0.01) == pytest.approx(tec_terms(-force, qvel, 0.01))
    assert tec_terms(force, qvel, 0.01)[0] == pytest.approx(tec_terms(force, -qvel, 0.01)[0])


def test_mean_squared_jerk_hand_computed() -> None:
    qacc = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 2.0]])
    # jerk = diff / 0.5 = [[2, 4], [4, 0]]; squares sum to 36 over (T - 1) * nv = 4 terms.
    assert mean_squared_jerk(qacc, dt=0.5) == pytest.approx(9.0)


def test_mean_squared_jerk_of_a_cubic_is_its_constant_jerk() -> None:
    dt = 0.01
    t = np.arange(100) * dt
    qacc = np.stack([6.0 * t, -12.0 * t + 1.0], axis=1)  # q = t^3 and -2 t^3 + t^2 / 2
    assert mean_squared_jerk(qacc, dt) == pytest.approx((36.0 + 144.0) / 2)
    assert mean_squared_jerk(qacc + 5.0, dt) == pytest.approx((36.0 + 144.0) / 2)


def test_mean_squared_jerk_needs_two_steps() -> None:
    with pytest.raises(ValueError, match="T >= 2"):
        mean_squared_jerk(np.zeros((1, 3)), 0.01)


def increments(jerk_sq: float, jerk_count: int, is_first: bool = False) -> dict:
    """One agent step's increments as DMCEnv emits them (all zero on a reset observation)."""
    tec = 0.0 if is_first else 1.0
    return {
        "is_first": is_first,
        "tec_work": tec,
        "tec_heat": 2 * tec,
        "jerk_sq": jerk_sq,
        "jerk_count": jerk_count,
    }


def test_episode_physics_sums_increments_and_restarts_on_is_first() -> None:
    episode = EpisodePhysics(nv=3)
    assert np.isnan(episode.result()["msj"])
    for obs in (increments(0.0, 0, is_first=True), increments(6.0, 1), increments(12.0, 2)):
        episode.add(obs)
    assert episode.result() == pytest.approx({"tec_work": 2.0, "tec_heat": 4.0, "msj": 18 / 9})
    episode.add(increments(0.0, 0, is_first=True))
    assert episode.result()["tec_work"] == 0.0 and episode.jerk_count == 0
