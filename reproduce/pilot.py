"""The cpu study's second-task pilot: train it, then say which task joins the study.

    python reproduce/pilot.py                 # trains what is missing (2 jobs), then pilot.csv
    python reproduce/pilot.py --jobs 1        # beside a running study, on the other core
    python reproduce/pilot.py --no-run        # only the tables, figures and pilot.csv

Trains `configs/experiment/cpu_pilot.yaml` (one R2-Dreamer seed per candidate task at
budget=cpu) through reproduce/study.py, with its options (complete runs skipped, interrupted ones
resumed, each run's score folder written as it completes), writes the pilot's tables and
learning curves, then `results/tables/cpu_pilot/<budget>/pilot.csv`: per task the final return,
the random and zero-action policies' returns on the same task (`results/trivial_policies/`) and the
multiple of random; `chosen` marks the task that joins cpu_study (`phbench.report.pilot`: the
largest multiple, if at least 2). The table and the decision are printed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import study

from phbench.report import artefacts, catalog, pilot, selection, trivial_policies
from phbench.rundir import records

EXPERIMENT = "cpu_pilot"


def parser() -> argparse.ArgumentParser:
    p = study.parser()
    p.description = __doc__.splitlines()[0]
    p.set_defaults(experiment=EXPERIMENT)
    p.add_argument(
        "--policies-dir",
        type=Path,
        default=trivial_policies.POLICIES_DIR,
        help="where <task>.csv of the random and zero-action policies are",
    )
    return p


def write_pilot(args: argparse.Namespace) -> Path:
    """pilot.csv of what is scored so far; prints the table and the decision."""
    experiment = catalog.experiment(args.experiment)
    chosen = selection.load(
        args.scores_dir, experiment.experiment_name, experiment.budget, experiment.tasks
    )
    base = trivial_policies.load_returns(args.policies_dir, experiment.tasks)
    table = pilot.pilot_table(chosen, base, experiment.tasks)
    out = artefacts.out_dir(args.tables_dir, experiment.experiment_name, chosen.budget)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "pilot.csv"
    records.atomic_write_text(path, pilot.to_csv(table))
    print(pilot.markdown(table))
    print(pilot.decision(table))
    for task in table.loc[table["random_return"].isna(), "task"]:
        print(
            f"no random-policy returns for {task}: python reproduce/trivial_policies.py "
            f"{task} --write"
        )
    return path


def main(argv: list[str] | None = None) -> Path:
    args = parser().parse_args(argv)
    failed = None
    try:
        study.run(args)
    except SystemExit as error:  # failed runs: the pilot is still read from what completed
        if error.code == records.STOPPED_EXIT:  # stopped by SIGTERM: nothing is written
            raise
        failed = error
    try:
        path = write_pilot(args)
    except (selection.SelectionError, records.RecordError) as error:
        if failed is not None:  # the study has said why already
            raise failed from None
        print(f"pilot.py: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    print(f"wrote {path}")
    if failed is not None:
        raise failed
    return path


if __name__ == "__main__":
    main()
