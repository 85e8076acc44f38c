"""Is a low final return the policy's mean or the policy itself? Its mean beside its samples.

    python reproduce/policy_modes.py results/runs/cpu_study/dreamerv3/walker_stand/seed0 [...]

Evaluations act with the policy's mean (`explore=False`, as the paper's protocol), training episodes
with its samples. For each run folder (with a checkpoint) this plays --episodes episodes of the
run's task both ways, from the same initial states (two probe envs with one seed,
`phbench.diagnostics.policy_returns`), and prints the return of each (mean ± sample std over the
episodes, then every episode's). A policy whose samples return much more than its mean has learnt a
behaviour that its deterministic version does not reproduce: the loss is in evaluation, not in the
world model or in training. Returns that split into high and low episodes say the policy depends on
where an episode starts, which 3 evaluation episodes cannot estimate.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from phbench.diagnostics import policy_returns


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
        out = policy_returns(run_dir, args.episodes)
        ways = (out["mean"], out["sampled"])
        cells = [f"{r.mean():.1f} ± {r.std(ddof=1):.1f}" for r in ways]
        cells += [" ".join(f"{x:.0f}" for x in r) for r in ways]
        print(f"| {run_dir} | {' | '.join(cells)} |", flush=True)


if __name__ == "__main__":
    main()
