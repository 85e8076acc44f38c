"""Returns of two policies that learn nothing, on a DMC task (the learning check's baselines).

    python reproduce/trivial_policies.py cartpole_balance --episodes 10 [--write]

Same env wrapper as training (action repeat 2, time limit 1000 env frames). `random`: uniform
actions in [-1, 1]. `zero`: the action 0 at every step, i.e. what an untrained actor does in
evaluation (its mean action starts near 0). On cartpole_balance doing nothing keeps the pole
up for a while and scores far above random, so a learner must beat both to show it learned.
`--write` saves the returns to results/trivial_policies/<task>.csv
(`phbench.report.trivial_policies`), where the learning-curve figures find them.
Frames are not rendered: neither policy looks.
"""

from __future__ import annotations

import argparse

import numpy as np

from phbench.envs.dmc import DMCEnv
from phbench.report import trivial_policies
from phbench.report.trivial_policies import POLICIES_DIR, write_returns

POLICIES = tuple(trivial_policies.POLICIES)


def measure_returns(task: str, episodes: int, policy: str, seed: int = 0) -> np.ndarray:
    """Episode returns (episodes,) of `policy` (one of POLICIES) from env seeds 10_000 + i."""
    if policy not in POLICIES:
        raise ValueError(f"unknown baseline policy {policy!r}; valid choices: {POLICIES}")
    rng = np.random.default_rng(seed)
    returns = []
    for episode in range(episodes):
        env = DMCEnv(task, seed=10_000 + episode, render=False)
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
    parser.add_argument("--write", action="store_true", help=f"save to {POLICIES_DIR}/")
    args = parser.parse_args()
    returns = {p: measure_returns(args.task, args.episodes, p) for p in POLICIES}
    for policy, values in returns.items():
        print(
            f"{args.task}: {policy} policy return {values.mean():.1f} +- "
            f"{values.std(ddof=1):.1f} over {len(values)} episodes"
        )
    if args.write:
        print(f"wrote {write_returns(POLICIES_DIR, args.task, returns)}")


if __name__ == "__main__":
    main()
