"""Measure complete runs' final checkpoints and put the result beside their committed scores.

    python reproduce/diagnose.py results/runs/cpu_study/hrssm/walker_stand/seed1
    python reproduce/diagnose.py --all results/runs/cpu_study     # every complete run below
                                                                  # with its checkpoint
    python reproduce/diagnose.py --episodes 20 --force RUN_DIR      # measure again
    python reproduce/diagnose.py --print RUN_DIR      # every episode and action row; writes nothing
    python reproduce/diagnose.py --all --no-export results/runs/cpu_check   # run folders only

For each complete run folder, `phbench.diagnostics.diagnose` writes ``<run>/diagnostics.json``
(the final policy over --episodes episodes from starts shared by every run, acting with its mean
and with its samples; the world model's action effects against MuJoCo), unless the folder
already has one (--force measures again); then the run's score folder is written again with it
(`export.export_run`, identical bytes otherwise), ready to commit (--no-export: not; the learning
check reads the run folder's). `reproduce/study.py` runs this for each run as it completes: a
checkpoint is not committed, so a run can only be measured on the machine that trained it.
Prints one line per run. --print measures any run folder with a checkpoint, complete or not, and
prints each episode's return and the action-effect rows (one per start state and constant
action) that diagnostics.json keeps only the summary of.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from phbench import diagnostics, paths
from phbench.rundir import export, reading, records


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+", help="complete run folders (roots with --all)")
    p.add_argument(
        "--all",
        action="store_true",
        help="every complete run below the roots with a checkpoint (--print: complete or not)",
    )
    p.add_argument("--force", action="store_true", help="measure runs that already have one")
    p.add_argument(
        "--episodes",
        type=int,
        default=diagnostics.EPISODES,
        help="episodes per way of acting (mean, samples)",
    )
    p.add_argument(
        "--horizon", type=int, default=diagnostics.HORIZON, help="agent steps per action rollout"
    )
    p.add_argument(
        "--starts",
        type=int,
        nargs="+",
        default=list(diagnostics.STARTS),
        help="agent steps of one episode where the constant actions are tried",
    )
    writes = p.add_mutually_exclusive_group()
    writes.add_argument(
        "--print",
        action="store_true",
        help="measure and print every episode's return and action row; write nothing",
    )
    writes.add_argument(
        "--no-export", action="store_true", help="write diagnostics.json in the run folder only"
    )
    p.add_argument("--scores-dir", type=Path, default=paths.SCORES_ROOT)
    p.add_argument(
        "--experiment", help="folder below --scores-dir (default: the run's experiment name)"
    )
    return p


def check(args: argparse.Namespace) -> None:
    """SystemExit naming the first setting that cannot be measured with."""
    if args.episodes < 2:
        raise SystemExit(f"diagnose.py: --episodes {args.episodes}: need at least 2 for a spread")
    if args.horizon < 1:
        raise SystemExit(f"diagnose.py: --horizon {args.horizon}: need at least 1 agent step")
    if min(args.starts) < 0:
        raise SystemExit(f"diagnose.py: --starts {min(args.starts)}: agent steps are 0 or more")


def folders(args: argparse.Namespace) -> list[Path]:
    """The run folders to measure; SystemExit naming the first that cannot be. Only what is
    written needs a complete run: diagnostics.json names the run by its summary.json."""
    if args.all:
        found = [run for root in args.runs for run in reading.find_runs(root)]
        found = [
            run
            for run in found
            if (args.print or records.is_complete(run)) and (run / records.CHECKPOINT_FILE).exists()
        ]
        if not found:
            kind = "run" if args.print else "complete run"
            raise SystemExit(
                f"diagnose.py: no {kind} with {records.CHECKPOINT_FILE} below "
                f"{', '.join(map(str, args.runs))}"
            )
        return found
    for run in args.runs:
        if not args.print and not records.is_complete(run):
            raise SystemExit(f"diagnose.py: {run}: not a complete run folder (no summary.json)")
        measured = not (args.print or args.force) and reading.read_diagnostics(run) is not None
        if not measured and not (run / records.CHECKPOINT_FILE).exists():
            raise SystemExit(f"diagnose.py: {run}: no {records.CHECKPOINT_FILE} to measure")
    return list(args.runs)


def text(value: float | None) -> str:
    return "nan" if value is None else f"{value:.2f}"  # diagnostics.json stores NaN as null


def line(run: Path, found: dict) -> str:
    mean, samples = (found[k] for k in ("policy_mean_returns", "policy_sample_returns"))
    effects = found["action_effects"]
    return (
        f"{run}: policy mean {sum(mean) / len(mean):.1f}, samples {sum(samples) / len(samples):.1f}"
        f" ({len(mean)} episodes each); action effect model / MuJoCo spread "
        f"{text(effects['spread_ratio'])}, rank rho {text(effects['rank_rho'])}"
    )


def details(run: Path, found: dict, rows: pd.DataFrame) -> str:
    """--print: the run's line, each episode's return both ways, then every action-effect row."""
    out = [line(run, found)]
    for way, key in (("mean", "policy_mean_returns"), ("samples", "policy_sample_returns")):
        returns = np.asarray(found[key], dtype=float)
        per_episode = " ".join(f"{r:.0f}" for r in returns)
        out.append(
            f"  policy {way}: {returns.mean():.1f} +- {returns.std(ddof=1):.1f}; "
            f"per episode {per_episode}"
        )
    horizon = found["action_effects_setup"]["horizon"]
    out.append(f"  {horizon}-step reward sums of each constant action, MuJoCo (real) and model:")
    table = rows.to_string(index=False, float_format=lambda v: f"{v:.2f}")
    out += [f"  {row}" for row in table.splitlines()]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    check(args)
    setup = {"episodes": args.episodes, "horizon": args.horizon, "starts": args.starts}
    for run in folders(args):
        if args.print:
            found, rows = diagnostics.measure(run, **setup)
            print(details(run, found, rows), flush=True)
            continue
        found = None if args.force else reading.read_diagnostics(run)
        if found is None:
            found = diagnostics.diagnose(run, **setup)
        if args.no_export:
            print(line(run, found), flush=True)
            continue
        folder = export.export_run(run, args.scores_dir, args.experiment)
        print(f"{line(run, found)}; scores {folder}", flush=True)


if __name__ == "__main__":
    main()
