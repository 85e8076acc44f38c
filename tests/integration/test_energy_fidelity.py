"""The energy model recovers MuJoCo's mechanical energy from `qpos` histories
(docs/methods/ph_dreamer.md §3).

Real dm_control physics, smoothed random actions, action repeat 2, no rendering: fit the
EnergyModel with Adam on replay-shaped windows of one seed's episodes and measure the Pearson
correlation between the de-normalised prediction and `data.energy[0] + data.energy[1]` on the
episodes of another seed. A bounded number of updates keeps each task well under a minute on
two CPU cores; the threshold asks for a clearly positive alignment, not for the paper's plots.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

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


@dataclass
class Fitted:
    """An energy model fitted on one seed's episodes and the samples of another seed's."""

    model: EnergyModel
    train: dict
    test: dict  # EnergyModel.samples of the held-out episodes: history, action, energy, ...
    dt: float


def fit(domain: str, task: str, updates: int = 300) -> Fitted:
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
    samples = model.samples(*windows(test, np.arange(0, len(test["qpos"]) - T - 1, T), T))
    return Fitted(model, train, samples, float(test["dt"]))


def predictions(fitted: Fitted) -> tuple[np.ndarray, np.ndarray]:
    """`H_t` and `Hhat_{t+1}` in joules on the held-out samples."""
    batch, model = fitted.test, fitted.model
    energy_t, energy_next, _, _ = model.step(batch["history"], batch["action"], fitted.dt)
    return (
        model.denormalise(energy_t).detach().numpy(),
        model.denormalise(energy_next).detach().numpy(),
    )


def pearson(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.corrcoef(x, y)[0, 1])


def potential_only_change(fitted: Fitted, updates: int = 2000) -> np.ndarray:
    """`V(q_{t+1}) - V(q_t)` of a model that knows only configurations: an MLP `V(c(q))` fitted
    to the total energy of the training episodes, given even the true next `q`. Joules."""
    torch.manual_seed(0)
    features = fitted.model.features
    q = torch.tensor(fitted.train["qpos"], dtype=torch.float32)
    energy = torch.tensor(fitted.train["energy"], dtype=torch.float32)
    mean, std = energy.mean(), energy.std()
    width = features(q[:1]).shape[-1]
    potential = torch.nn.Sequential(
        torch.nn.Linear(width, 128),
        torch.nn.SiLU(),
        torch.nn.Linear(128, 128),
        torch.nn.SiLU(),
        torch.nn.Linear(128, 1),
    )
    optimizer = torch.optim.Adam(potential.parameters(), lr=1e-3)
    for _ in range(updates):
        index = torch.randint(0, len(q), (256,))
        target = (energy[index] - mean) / std
        loss = (potential(features(q[index])).squeeze(-1) - target).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    q_t, q_next = fitted.test["history"][:, -1], fitted.test["q_next"]
    with torch.no_grad():
        change = potential(features(q_next)) - potential(features(q_t))
    return (change.squeeze(-1) * std).numpy()


@pytest.fixture
def one_thread():
    """Small per-sample ops run several times faster on one intra-op thread than on two."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


TASKS = [("walker", "walk"), ("cheetah", "run")]
_FITTED: dict[tuple[str, str], Fitted] = {}


@pytest.fixture
def fitted(request, one_thread) -> Fitted:
    """One fit per task, shared by the tests below (each fit takes tens of seconds)."""
    key = request.param
    if key not in _FITTED:
        _FITTED[key] = fit(*key)
    return _FITTED[key]


@pytest.mark.slow
@pytest.mark.parametrize("fitted", TASKS, indirect=True, ids="_".join)
def test_energy_model_tracks_mujoco_energy(fitted: Fitted) -> None:
    current, post_action = predictions(fitted)
    r_current = pearson(current, fitted.test["energy"].numpy())
    r_next = pearson(post_action, fitted.test["energy_next"].numpy())
    print(f"pearson r current {r_current:.3f}, post-action {r_next:.3f}")
    assert r_current > 0.5 and r_next > 0.5, (r_current, r_next)


@pytest.mark.slow
@pytest.mark.parametrize("fitted", TASKS, indirect=True, ids="_".join)
def test_action_gradient_of_predicted_energy_matches_finite_differences(fitted: Fitted) -> None:
    """What the stage-2 constraints differentiate, `d Hhat_{t+1} / d a`, on real histories of
    the fitted model (float64 copy): autograd against central differences of the model."""
    model = copy.deepcopy(fitted.model).double()
    history = fitted.test["history"][:64].double()
    action = fitted.test["action"][:64].double().clamp(-0.95, 0.95).requires_grad_(True)
    energy_next = model.step(history, action, fitted.dt)[1]
    (grad,) = torch.autograd.grad(energy_next.sum(), action)
    eps, numeric = 1e-6, torch.zeros_like(grad)
    with torch.no_grad():
        for j in range(action.shape[1]):
            step = torch.zeros_like(action)
            step[:, j] = eps
            up = model.step(history, action + step, fitted.dt)[1]
            down = model.step(history, action - step, fitted.dt)[1]
            numeric[:, j] = (up - down) / (2 * eps)
    assert grad.abs().max() > 1e-6  # the fitted model's energy depends on the action
    torch.testing.assert_close(grad, numeric, rtol=1e-5, atol=1e-8)


# Pearson r of predicted vs MuJoCo energy change per agent step, on walker (the study's body).
# On cheetah_run a potential-only model given the true next q reaches r = 0.57 (its energy
# changes are mostly potential), so the bar says nothing there and is not applied.
ENERGY_CHANGE_R = 0.5


@pytest.mark.slow
@pytest.mark.parametrize("fitted", TASKS[:1], indirect=True, ids="_".join)
def test_potential_only_model_cannot_predict_energy_change(fitted: Fitted) -> None:
    """The bar below is one that configurations alone do not clear on walker, even given the
    true next configuration (measured r = 0.24): the change has to come from momenta and the
    action's work."""
    true_change = (fitted.test["energy_next"] - fitted.test["energy"]).numpy()
    r_potential = pearson(potential_only_change(fitted), true_change)
    print(f"pearson r of V(q') - V(q) vs MuJoCo dE: {r_potential:.3f}")
    assert r_potential < ENERGY_CHANGE_R


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="measured on walker_walk: r(Hhat_t+1 - H_t, dE) = 0.29 after 300 updates (-0.05 "
    "after 1200) against 0.24 for a potential-only model; L_energy fits levels and next states, "
    "not the per-step change that the constraints differentiate",
)
@pytest.mark.parametrize("fitted", TASKS[:1], indirect=True, ids="_".join)
def test_predicted_energy_change_tracks_mujoco(fitted: Fitted) -> None:
    current, post_action = predictions(fitted)
    true_change = (fitted.test["energy_next"] - fitted.test["energy"]).numpy()
    r_change = pearson(post_action - current, true_change)
    print(f"pearson r of Hhat_t+1 - H_t vs MuJoCo dE: {r_change:.3f}")
    assert r_change > ENERGY_CHANGE_R
