"""Does a trained world model know what actions do? Counterfactual rollouts against MuJoCo.

    python reproduce/action_effects.py results/runs/cpu_check/r2dreamer/cartpole_balance/seed0
    python reproduce/action_effects.py --all results/runs/cpu_check

For each run folder (with a checkpoint), runs `phbench.metrics.action_effects` on one episode
of the run's task in its probe env (`phbench.diagnostics.action_effect_rows`), writes
`<run>/action_effects.csv` (one row per start state and constant action: real and model H-step
reward sums) and prints the mean spread over actions in MuJoCo and in the model, their ratio,
and the mean rank correlation.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from phbench import diagnostics
from phbench.metrics.action_effects import summarize
from phbench.rundir import reading


def measure(run_dir: Path, horizon: int, starts: list[int]) -> dict[str, float]:
    return summarize(diagnostics.action_effect_rows(run_dir, horizon, starts))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="run folders (or roots with --all)")
    parser.add_argument("--all", action="store_true", help="every run with a checkpoint below")
    parser.add_argument(
        "--horizon", type=int, default=diagnostics.HORIZON, help="agent steps per rollout"
    )
    parser.add_argument("--starts", type=int, nargs="+", default=list(diagnostics.STARTS))
    args = parser.parse_args()
    folders = args.runs
    if args.all:
        folders = [p for root in args.runs for p in reading.find_runs(root)]
    folders = [p for p in folders if (p / "checkpoints" / "last.ckpt").exists()]
    if not folders:
        raise SystemExit(f"no run folder with checkpoints/last.ckpt in {args.runs}")
    print("| run | real spread | model spread | model / real | rank rho |\n|---|---|---|---|---|")
    for folder in folders:
        s = measure(folder, args.horizon, args.starts)
        print(
            f"| {folder} | {s['real_spread']:.2f} | {s['model_spread']:.2f} | "
            f"{s['spread_ratio']:.2f} | {s['rank_rho']:.2f} |"
        )


if __name__ == "__main__":
    main()
