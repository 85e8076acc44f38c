"""Measure complete runs' final checkpoints and put the result beside their committed scores.

    python reproduce/diagnose.py results/runs/cpu_study/hrssm/walker_stand/seed1
    python reproduce/diagnose.py --all results/runs/cpu_study     # every complete run below
                                                                  # with its checkpoint
    python reproduce/diagnose.py --episodes 20 --force RUN_DIR      # measure again

For each complete run folder, `phbench.diagnostics.diagnose` writes ``<run>/diagnostics.json``
(the final policy over --episodes episodes from starts shared by every run, acting with its mean
and with its samples; the world model's action effects against MuJoCo), unless the folder
already has one (--force measures again); then the run's score folder is written again with it
(`export.export_run`, identical bytes otherwise), ready to commit. `reproduce/study.py` runs
this for each run as it completes: a checkpoint is not committed, so a run can only be measured
on the machine that trained it. Prints one line per run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from phbench import diagnostics, paths
from phbench.rundir import export, reading, records


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+", help="complete run folders (roots with --all)")
    p.add_argument("--all", action="store_true", help="every complete run below the roots")
    p.add_argument("--force", action="store_true", help="measure runs that already have one")
    p.add_argument(
        "--episodes",
        type=int,
        default=diagnostics.EPISODES,
        help="episodes per way of acting (mean, samples)",
    )
    p.add_argument("--scores-dir", type=Path, default=paths.SCORES_ROOT)
    p.add_argument(
        "--experiment", help="folder below --scores-dir (default: the run's experiment name)"
    )
    return p


def folders(args: argparse.Namespace) -> list[Path]:
    """The run folders to measure; SystemExit naming the first that cannot be."""
    if args.all:
        found = [run for root in args.runs for run in reading.find_runs(root)]
        found = [
            run
            for run in found
            if records.is_complete(run) and (run / records.CHECKPOINT_FILE).exists()
        ]
        if not found:
            raise SystemExit(f"diagnose.py: no complete run below {', '.join(map(str, args.runs))}")
        return found
    for run in args.runs:
        if not records.is_complete(run):
            raise SystemExit(f"diagnose.py: {run}: not a complete run folder (no summary.json)")
        measured = not args.force and reading.read_diagnostics(run) is not None
        if not measured and not (run / records.CHECKPOINT_FILE).exists():
            raise SystemExit(f"diagnose.py: {run}: no {records.CHECKPOINT_FILE} to measure")
    return list(args.runs)


def line(run: Path, found: dict) -> str:
    mean, samples = (found[k] for k in ("policy_mean_returns", "policy_sample_returns"))
    effects = found["action_effects"]

    def text(value: float | None) -> str:
        return "nan" if value is None else f"{value:.2f}"

    return (
        f"{run}: policy mean {sum(mean) / len(mean):.1f}, samples {sum(samples) / len(samples):.1f}"
        f" ({len(mean)} episodes each); action effect model / MuJoCo spread "
        f"{text(effects['spread_ratio'])}, rank rho {text(effects['rank_rho'])}"
    )


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    if args.episodes < 2:
        raise SystemExit(f"diagnose.py: --episodes {args.episodes}: need at least 2 for a spread")
    for run in folders(args):
        found = None if args.force else reading.read_diagnostics(run)
        if found is None:
            found = diagnostics.diagnose(run, episodes=args.episodes)
        folder = export.export_run(run, args.scores_dir, args.experiment)
        print(f"{line(run, found)}; scores {folder}", flush=True)


if __name__ == "__main__":
    main()
