"""Log phase volume against the analytic value of Gaussian clouds."""

import numpy as np
import pytest

from phbench.metrics import phase_volume


def test_lpv_of_rotated_gaussian_matches_analytic() -> None:
    rng = np.random.default_rng(0)
    sigma = np.geomspace(3.0, 0.05, 40)  # distinct axes; only the 32 largest count
    rotation, _ = np.linalg.qr(rng.normal(size=(40, 40)))
    states = (rng.normal(size=(40_000, 40)) * sigma) @ rotation.T + 5.0
    expected = np.log(sigma[:32]).sum()
    assert phase_volume.log_phase_volume(states) == pytest.approx(expected, abs=0.05)


def test_lpv_scales_by_k_log_c() -> None:
    states = np.random.default_rng(1).normal(size=(200, 40))
    base = phase_volume.log_phase_volume(states)
    assert phase_volume.log_phase_volume(2.0 * states) == pytest.approx(base + 32 * np.log(2.0))


def test_lpv_refuses_degenerate_clouds() -> None:
    with pytest.raises(ValueError, match="more than 32"):
        phase_volume.log_phase_volume(np.zeros((20, 40)))
    flat = np.random.default_rng(2).normal(size=(100, 40))
    flat[:, 10:] = 0.0  # rank 10 < k
    with pytest.raises(ValueError, match="fewer than k"):
        phase_volume.log_phase_volume(flat)


def test_burn_in_is_per_episode() -> None:
    states = np.arange(2 * 15 * 3, dtype=float).reshape(2, 15, 3)
    stacked = phase_volume.phase_states({"deter_phys": states}, "deter_phys")
    np.testing.assert_array_equal(stacked, np.concatenate([states[0, 10:], states[1, 10:]]))
    flat = {"deter_phys": states.reshape(30, 3), "is_first": np.arange(30) % 15 == 0}
    np.testing.assert_array_equal(phase_volume.phase_states(flat, "deter_phys"), stacked)


def test_groups_and_reduction() -> None:
    lpv = {
        "cheetah_run": 10.0,
        "walker_walk": 1.0,
        "walker_run": 2.0,
        "walker_stand": 6.0,
        "hopper_hop": 4.0,
    }
    groups = phase_volume.group_lpv(lpv)
    assert groups["walker_domain"] == 3.0 and groups["cheetah_run"] == 10.0
    assert np.isnan(groups["reacher_easy"])  # missing task -> missing group
    # The paper's group (A): 100 (14.276 - 13.227) / 14.276 = 7.35%.
    pct, nats = phase_volume.reduction(14.276, 13.227)
    assert round(pct, 2) == 7.35 and nats == pytest.approx(1.049)


def test_pca_projection_orders_components() -> None:
    rng = np.random.default_rng(4)
    states = rng.normal(size=(500, 5)) * np.array([0.1, 5.0, 1.0, 0.2, 0.3])
    projected, ratio = phase_volume.pca_project(states)
    assert projected.shape == (500, 3) and np.all(np.diff(ratio) <= 0)
    assert np.var(projected[:, 0]) == pytest.approx(np.var(states[:, 1]), rel=1e-3)
