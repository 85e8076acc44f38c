"""Returns of two policies that learn nothing, on a DMC task (the learning check's baselines).

    python reproduce/baseline_policies.py cartpole_balance --episodes 10

Same env wrapper as training (action repeat 2, time limit 1000 env frames). `random`: uniform
actions in [-1, 1]. `zero`: the action 0 at every step, i.e. what an untrained actor does in
evaluation (its mean action starts near 0). On cartpole_balance doing nothing keeps the pole
up for a while and scores far above random, so a learner must beat both to show it learned.
"""

from __future__ import annotations

import argparse

import numpy as np

from phbench.envs.dmc import DMCEnv

POLICIES = ("random", "zero")


def baseline_returns(task: str, episodes: int, policy: str, seed: int = 0) -> np.ndarray:
    """Episode returns (episodes,) of `policy` (one of POLICIES) from env seeds 10_000 + i."""
    if policy not in POLICIES:
        raise ValueError(f"unknown baseline policy {policy!r}; valid choices: {POLICIES}")
    rng = np.random.default_rng(seed)
    returns = []
    for episode in range(episodes):
        env = DMCEnv(task, seed=10_000 + episode)
        obs, total = env.reset(), 0.0
        while not obs["is_last"]:
            if policy == "random":
                action = rng.uniform(-1.0, 1.0, env.act_dim)
            else:
                action = np.zeros(env.act_dim)
            obs = env.step(action)
            total += float(obs["reward"])
        returns.append(total)
        env.close()
    return np.array(returns)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args()
    for policy in POLICIES:
        returns = baseline_returns(args.task, args.episodes, policy)
        print(
            f"{args.task}: {policy} policy return {returns.mean():.1f} +- "
            f"{returns.std(ddof=1):.1f} over {len(returns)} episodes"
        )


if __name__ == "__main__":
    main()
