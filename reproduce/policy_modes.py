"""Is a low final return the policy's mean or the policy itself? Its mean beside its samples.

    python reproduce/policy_modes.py results/runs/cpu_study/dreamerv3/walker_stand/seed0 [...]

Evaluations act with the policy's mean (`explore=False`, as the paper's protocol), training episodes
with its samples. For each run folder (with a checkpoint) this plays --episodes episodes of the
run's task both ways, from the same initial states (two probe envs with one seed,
`phbench.probes.probe_env`; `torch.manual_seed(0)` before each way, since the posterior's latent is
sampled whichever way the policy acts), and prints the return of each (mean ± sample std over the
episodes, then every episode's). A policy whose samples return much more than its mean has learnt a
behaviour that its deterministic version does not reproduce: the loss is in evaluation, not in the
world model or in training. Returns that split into high and low episodes say the policy depends on
where an episode starts, which 3 evaluation episodes cannot estimate.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from phbench.probes import LoadedRun, collect_trajectories, load_run, probe_env


def episode_returns(loaded: LoadedRun, episodes: int, explore: bool) -> np.ndarray:
    """(episodes,) returns of the loaded policy in its env, acting with samples if `explore`
    (a reset's observation carries reward 0, so an episode's return is its rewards' sum)."""
    rewards = collect_trajectories(loaded, episodes, explore=explore)["reward"]
    return rewards.astype(np.float64).sum(axis=1)


def measure(run_dir: Path, episodes: int) -> dict[str, np.ndarray]:
    loaded = load_run(run_dir)
    try:
        torch.manual_seed(0)
        mean = episode_returns(loaded, episodes, explore=False)
    finally:
        loaded.env.close()
    loaded.env = probe_env(loaded.cfg)  # the same initial states again
    try:
        torch.manual_seed(0)
        sampled = episode_returns(loaded, episodes, explore=True)
    finally:
        loaded.env.close()
    return {"mean": mean, "sampled": sampled}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="run folders with a checkpoint")
    parser.add_argument("--episodes", type=int, default=5, help="episodes per way of acting")
    args = parser.parse_args()
    if args.episodes < 2:
        parser.error(f"--episodes {args.episodes}: need at least 2 for a std")
    print("| run | policy mean: return | policy samples: return | mean, per episode | samples |")
    print("|---|---|---|---|---|")
    for run_dir in args.runs:
        out = measure(run_dir, args.episodes)
        ways = (out["mean"], out["sampled"])
        cells = [f"{r.mean():.1f} ± {r.std(ddof=1):.1f}" for r in ways]
        cells += [" ".join(f"{x:.0f}" for x in r) for r in ways]
        print(f"| {run_dir} | {' | '.join(cells)} |", flush=True)


if __name__ == "__main__":
    main()
