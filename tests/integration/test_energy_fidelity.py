"""The energy model recovers MuJoCo's mechanical energy from `qpos` histories (methods.md §2.6.3).

Real dm_control physics, smoothed random actions, action repeat 2, no rendering: fit the
EnergyModel with Adam on replay-shaped windows of one seed's episodes and measure the Pearson
correlation between the de-normalised prediction and `data.energy[0] + data.energy[1]` on the
episodes of another seed. A bounded number of updates keeps each task well under a minute on
two CPU cores; the threshold asks for a clearly positive alignment, not for the paper's plots.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from dm_control import suite

from phbench.ph.energy_model import EnergyModel, JointSpec

ACTION_REPEAT = 2


def record(domain: str, task: str, seed: int, steps: int) -> dict[str, np.ndarray | float]:
    """Agent-step arrays in the replay's layout: stored action[w] is chosen after seeing w.

    Shapes: qpos (S, d_q), energy (S,), action (S, A), is_first (S,).
    """
    env = suite.load(domain, task, task_kwargs={"random": seed})
    physics = env.physics
    physics.model.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_ENERGY)  # before reset
    rng = np.random.default_rng(seed)
    act_dim = env.action_spec().shape[0]
    arrays: dict[str, list] = {"qpos": [], "energy": [], "action": [], "is_first": []}
    time_step, action, is_first = env.reset(), np.zeros(act_dim), True
    for _ in range(steps):
        if time_step.last():
            time_step, is_first = env.reset(), True
        arrays["qpos"].append(physics.data.qpos.copy())
        arrays["energy"].append(float(physics.data.energy.sum()))
        arrays["is_first"].append(is_first)
        # smoothed random actions reach saturation, which MuJoCo clamps to ctrlrange
        action = np.clip(0.7 * action + 0.45 * rng.uniform(-1.5, 1.5, act_dim), -1.5, 1.5)
        arrays["action"].append(action.copy())
        for _ in range(ACTION_REPEAT):
            time_step = env.step(action)
            if time_step.last():
                break
        is_first = False
    out: dict[str, np.ndarray | float] = {k: np.asarray(v) for k, v in arrays.items()}
    out["dt"] = ACTION_REPEAT * env.control_timestep()
    out["spec"] = JointSpec.from_physics(physics)
    return out


def windows(data: dict, starts: np.ndarray, T: int) -> tuple[torch.Tensor, ...]:
    """Replay windows of T + 1 steps (context included) -> qpos, energy, action, is_first.

    Shapes: -> (B, T+1, d_q), (B, T+1), (B, T, A), (B, T).
    """
    index = starts[:, None] + np.arange(T + 1)  # (B, T+1) window steps
    qpos = torch.tensor(data["qpos"][index], dtype=torch.float32)
    energy = torch.tensor(data["energy"][index], dtype=torch.float32)
    action = torch.tensor(data["action"][index[:, :-1]], dtype=torch.float32)  # led to w + 1
    is_first = torch.tensor(data["is_first"][index[:, 1:]], dtype=torch.float32)  # batch steps
    return qpos, energy, action, is_first


def fit_and_score(domain: str, task: str, updates: int = 300) -> tuple[float, float]:
    """Pearson r of (H_t, E_t) and (Hhat_{t+1}, E_{t+1}) on held-out episodes."""
    torch.manual_seed(0)
    train, test = record(domain, task, 0, 3000), record(domain, task, 1, 1000)
    model = EnergyModel(train["spec"], train["action"].shape[1])
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    rng, T = np.random.default_rng(0), 32
    for _ in range(updates):
        starts = rng.integers(0, len(train["qpos"]) - T - 1, 16)
        loss, _ = model.loss(*windows(train, starts, T), train["dt"])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.freeze()
    batch = model.samples(*windows(test, np.arange(0, len(test["qpos"]) - T - 1, T), T))
    energy_t, energy_next, _, _ = model.step(batch["history"], batch["action"], test["dt"])
    current = model.denormalise(energy_t).detach().numpy()
    post_action = model.denormalise(energy_next).detach().numpy()
    r_current = float(np.corrcoef(current, batch["energy"].numpy())[0, 1])
    r_next = float(np.corrcoef(post_action, batch["energy_next"].numpy())[0, 1])
    print(f"{domain}_{task}: pearson r current {r_current:.3f}, post-action {r_next:.3f}")
    return r_current, r_next


@pytest.fixture
def one_thread():
    """Small per-sample ops run several times faster on one intra-op thread than on two."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.slow
@pytest.mark.usefixtures("one_thread")
@pytest.mark.parametrize(("domain", "task"), [("walker", "walk"), ("cheetah", "run")])
def test_energy_model_tracks_mujoco_energy(domain: str, task: str) -> None:
    r_current, r_next = fit_and_score(domain, task)
    assert r_current > 0.5 and r_next > 0.5, (r_current, r_next)
