"""Return of a uniformly random policy on a DMC task (the learning check's baseline).

    python reproduce/random_policy.py cartpole_balance --episodes 10

Uses the same env wrapper as training (action repeat 2, time limit 1000 env frames) with
uniform actions in [-1, 1]; prints mean and std of the episode returns.
"""

from __future__ import annotations

import argparse

import numpy as np

from phbench.envs.dmc import DMCEnv


def random_returns(task: str, episodes: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    returns = []
    for episode in range(episodes):
        env = DMCEnv(task, seed=10_000 + episode)
        obs, total = env.reset(), 0.0
        while not obs["is_last"]:
            obs = env.step(rng.uniform(-1.0, 1.0, env.act_dim))
            total += float(obs["reward"])
        returns.append(total)
        env.close()
    return np.array(returns)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args()
    returns = random_returns(args.task, args.episodes)
    print(
        f"{args.task}: random policy return {returns.mean():.1f} +- {returns.std():.1f} "
        f"over {len(returns)} episodes"
    )


if __name__ == "__main__":
    main()
