"""Counterfactual action effects: does a world model know what its actions do?

From real states of one evaluation-mode episode, every constant action of a grid is executed
for H agent steps twice: in MuJoCo (the env restored to the state before each action) and in
the world model's prior (`img_step` from the posterior at that state, rewards from the reward
head). Per start state this gives the H-step reward sum of each action in both worlds. A model
that has learned the action's effect predicts the real *spread* over actions (max - min) and
ranks the actions as MuJoCo does (Spearman rank correlation near 1); a model that only knows
how much reward a state earns predicts about the same sum for every action.

`reproduce/diagnose.py` measures it (`phbench.diagnostics`, into diagnostics.json); the
diagnostics table and `make learning-check` report it beside each run's returns, to tell a world
model that has not learned what actions do from a policy that fails with a world model that has.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
import torch

from phbench.envs.dmc import DMCEnv
from phbench.nets.rssm import State

ACTION_GRID = (-1.0, -0.5, 0.0, 0.5, 1.0)


def _batched(obs: dict) -> dict[str, np.ndarray]:
    return {key: np.asarray(value)[None] for key, value in obs.items()}


@torch.no_grad()
def model_return(agent, latent, action: np.ndarray, horizon: int, samples: int = 16) -> float:
    """Sum of the reward head's predictions over `horizon` prior steps with a constant action,
    averaged over `samples` rollouts (the prior's latents are sampled). `latent`: State (1, ...)."""
    state = State(
        latent.deter.expand(samples, -1), latent.stoch.expand(samples, -1, -1)
    )  # (K, ...)
    const = torch.as_tensor(action, dtype=torch.float32, device=agent.device)
    const = const.expand(samples, -1)  # (K, A)
    total = torch.zeros(samples)
    for _ in range(horizon):
        state = agent.dynamics.img_step(state, const)
        total += agent.behavior.twohot.mean(agent.reward_head(agent.dynamics.feat(state))).cpu()
    return float(total.mean())


def real_return(env: DMCEnv, snapshot, action: np.ndarray, horizon: int) -> float:
    """Sum of MuJoCo's rewards over `horizon` agent steps with a constant action from `snapshot`
    (fewer steps if the episode ends); the env is left at `snapshot`."""
    env.restore(snapshot)
    total = 0.0
    for _ in range(horizon):
        obs = env.step(action)
        total += float(obs["reward"])
        if obs["is_last"]:
            break
    env.restore(snapshot)
    return total


@torch.no_grad()
def action_effects(
    agent,
    env: DMCEnv,
    starts: Sequence[int] = (10, 30, 50, 70),
    horizon: int = 15,
    grid: Sequence[float] = ACTION_GRID,
) -> pd.DataFrame:
    """One row per (start step, constant action): real and model H-step reward sums.

    The episode is driven by the agent's evaluation policy (its mean); at each agent step in
    `starts` every action of `grid` (the same value on every action dim) is tried in both
    worlds (the model's sum is a mean over sampled rollouts; MuJoCo is deterministic).
    Columns: start, action, real_return, model_return.
    """
    obs = env.reset()
    state = None
    rows = []
    for step in range(max(starts) + 1):
        action, state = agent.act(_batched(obs), state, explore=False)
        if step in starts:
            snapshot = env.snapshot()
            for value in grid:
                constant = np.full(env.act_dim, value, dtype=np.float32)
                rows.append(
                    {
                        "start": step,
                        "action": value,
                        "real_return": real_return(env, snapshot, constant, horizon),
                        "model_return": model_return(agent, state.latent, constant, horizon),
                    }
                )
        obs = env.step(action[0])
        if obs["is_last"]:
            break
    return pd.DataFrame(rows)


def _ranks(values: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(values, kind="stable"), kind="stable").astype(float)


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rho (Pearson r of ranks; no tie correction). NaN if either is constant."""
    rx, ry = _ranks(np.asarray(x)), _ranks(np.asarray(y))
    if np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def summarize(rows: pd.DataFrame) -> dict[str, float]:
    """Means over start states: real and model spread over actions, their ratio, rank rho."""
    per_start = rows.groupby("start").apply(
        lambda g: pd.Series(
            {
                "real_spread": np.ptp(g["real_return"]),
                "model_spread": np.ptp(g["model_return"]),
                "rank_rho": rank_correlation(g["real_return"].values, g["model_return"].values),
            }
        ),
        include_groups=False,
    )
    real, model = per_start["real_spread"].mean(), per_start["model_spread"].mean()
    return {
        "real_spread": float(real),
        "model_spread": float(model),
        "spread_ratio": float(model / real) if real > 0 else float("nan"),
        "rank_rho": float(per_start["rank_rho"].mean()),
    }
