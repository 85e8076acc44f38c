"""Is the energy model's action gradient physical? (docs/metrics.md §15)

The stage-2 constraints differentiate the energy model's next-step energy `Hhat_{t+1}(q_hist, a)`
with respect to the action. Along episodes of a policy, at states s_t with a valid q history,
this compares `grad_a Hhat` with MuJoCo's own: the central difference of the true energy
(potential + kinetic) after one agent step (action repeat included) under `a +/- delta e_j`, the
physics state saved and restored around each try (`DMCEnv.snapshot` / `restore`). Beside it two
predictors that know no physics: the gradient of `|a|^2` (`2a`, what `action_l2` follows) and a
random direction.

Per state and predictor: the cosine with MuJoCo's gradient, averaged per episode and then over
episodes, the interval over episodes (states along one episode are correlated); per (state,
action dim): whether the signs agree (dims where MuJoCo's difference is exactly 0 are left out);
over all (state, dim) pairs: Spearman's rho between predictor and MuJoCo.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import torch
from scipy import stats

from phbench.envs import VectorEnv
from phbench.metrics.stats import t_interval
from phbench.ph.ph_rssm import scale_action

DELTA = 0.05  # action perturbation (actions lie in [-1, 1])
EPISODES = 5
EVERY = 10  # agent steps between measured states along an episode
PREDICTORS = ("model", "action_l2", "random")


def mujoco_gradient(env, action: np.ndarray, delta: float = DELTA) -> np.ndarray:
    """(A,) central differences of the true energy after one agent step from the env's current
    state, per action dim (one-sided where `a +/- delta` leaves [-1, 1]). The env is left in the
    state it was in."""
    start = env.snapshot()
    grad = np.zeros(len(action))
    for j in range(len(action)):
        hi, lo = min(action[j] + delta, 1.0), max(action[j] - delta, -1.0)
        energies = []
        for value in (hi, lo):
            tried = action.astype(np.float64).copy()
            tried[j] = value
            energies.append(float(np.sum(env.step(tried)["energy"])))
            env.restore(start)
        grad[j] = (energies[0] - energies[1]) / (hi - lo)
    return grad


def model_gradient(agent, history: np.ndarray, action: np.ndarray) -> np.ndarray:
    """(A,) `grad_a Hhat_{t+1}` of the agent's energy model at one state."""
    model = agent.energy_model
    dtype = model.tcn_out.weight.dtype
    q = torch.as_tensor(history[None], dtype=dtype)
    a = scale_action(torch.as_tensor(action[None], dtype=dtype)).detach().requires_grad_(True)
    with torch.enable_grad():
        _, energy_next, _, _ = model.step(q, a, agent.dt)
        (grad,) = torch.autograd.grad(energy_next.sum(), a)
    return grad[0].double().numpy()


@torch.no_grad()
def measure(
    agent, env: VectorEnv, episodes: int = EPISODES, every: int = EVERY, seed: int = 0
) -> pd.DataFrame:
    """One row per (state, action dim): episode, step, dim, and the `mujoco`, `model`,
    `action_l2` and `random` gradient components. `env`: one in-process env (parallel=False);
    the policy acts with its mean; `seed` seeds the random direction and the latent noise."""
    if agent.energy_model is None:
        raise ValueError(f"{agent.name} has no energy model: nothing to compare")
    k = agent.energy_model.history
    random = np.random.default_rng(seed)
    torch.manual_seed(seed)
    local = env.local_env()
    rows = []
    for e in range(episodes):
        obs = env.reset()
        state, qpos, step = None, [np.asarray(obs["qpos"][0], dtype=np.float64)], 0
        while not obs["is_last"][0]:
            action, state = agent.act(obs, state, explore=False)
            a = np.asarray(action[0], dtype=np.float64)
            if step >= k - 1 and step % every == 0:
                truth = mujoco_gradient(local, a)
                model = model_gradient(agent, np.stack(qpos[-k:]), a)
                guesses = {"model": model, "action_l2": 2 * a, "random": random.normal(size=len(a))}
                for j in range(len(a)):
                    rows.append(
                        {"episode": e, "step": step, "dim": j, "mujoco": truth[j]}
                        | {name: float(g[j]) for name, g in guesses.items()}
                    )
            obs = env.step(action)
            qpos.append(np.asarray(obs["qpos"][0], dtype=np.float64))
            step += 1
    return pd.DataFrame(rows)


def cosines(rows: pd.DataFrame, predictor: str) -> pd.Series:
    """Per state, indexed by (episode, step): cos(predictor, mujoco); NaN where either vector
    is 0."""
    out = {}
    for key, state in rows.groupby(["episode", "step"], sort=True):
        x, y = state[predictor].to_numpy(), state["mujoco"].to_numpy()
        norm = np.linalg.norm(x) * np.linalg.norm(y)
        out[key] = float(x @ y / norm) if norm > 0 else float("nan")
    return pd.Series(out, dtype=np.float64).rename_axis(["episode", "step"])


def summarize(rows: pd.DataFrame) -> pd.DataFrame:
    """Per predictor: states, episodes, the cosine averaged per episode then over episodes with
    its t 95% interval over episodes (states along one episode are correlated, episodes are
    not), the fraction of (state, dim) pairs whose signs agree, and Spearman's rho over all
    pairs."""
    out = []
    moved = rows[rows["mujoco"] != 0]
    for name in PREDICTORS:
        cos = cosines(rows, name).dropna()
        per_episode = cos.groupby(level="episode").mean().to_numpy()
        mean = float(per_episode.mean()) if len(per_episode) else float("nan")
        low, high = t_interval(per_episode)
        agree = (
            float((np.sign(moved[name]) == np.sign(moved["mujoco"])).mean())
            if len(moved)
            else float("nan")
        )
        rho = (
            float(stats.spearmanr(rows[name], rows["mujoco"]).statistic)
            if len(rows) > 2
            else float("nan")
        )
        out.append(
            {
                "predictor": name,
                "states": len(cos),
                "episodes": len(per_episode),
                "cosine": mean,
                "cosine_low": low,
                "cosine_high": high,
                "sign_agreement": agree,
                "spearman": rho,
            }
        )
    return pd.DataFrame(out)
