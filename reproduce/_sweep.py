"""Shared command line of the reproduce/ scripts: run an experiment's sweep, then aggregate.

Every script is ``python reproduce/<artefact>.py [--budget B] [--no-run] [--runs-root DIR]``:

1. unless ``--no-run``: ``python -m phbench.train -m experiment=<experiment> budget=<B>`` (a Hydra
   multirun; completed runs are skipped and preempted ones resume, so re-running finishes a sweep);
2. read the run records under ``<runs-root>/<experiment>``, write the score file
   ``results/scores/<experiment>_<B>.csv.gz`` and the artefact (tables or figures), and print
   which (method, task) cells are missing.

The scripts read records, never live training objects (design.md, Tables and figures).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from phbench.results import aggregate, tables
from phbench.results.aggregate import TableData
from phbench.results.records import RunRecord

Builder = Callable[[Sequence[RunRecord], argparse.Namespace, dict], TableData]


def parser(description: str, experiment: str) -> argparse.ArgumentParser:
    """Arguments shared by every reproduce script."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--experiment", default=experiment, help="configs/experiment/<name>.yaml")
    p.add_argument("--budget", default="smoke", help="configs/budget/<name>.yaml: smoke|cpu|paper")
    p.add_argument("--no-run", action="store_true", help="only aggregate existing run records")
    p.add_argument("--runs-root", type=Path, default=Path("results/runs"))
    p.add_argument("--scores-dir", type=Path, default=Path("results/scores"))
    p.add_argument("--out", type=Path, default=None, help="default results/tables or figures")
    p.add_argument(
        "--reference",
        type=Path,
        default=Path("results/reference"),
        help="the paper's numbers; 'none' to leave them out",
    )
    p.add_argument("--methods", type=_ids, default=None, help="comma-separated method ids")
    p.add_argument("--tasks", type=_ids, default=None, help="comma-separated tasks")
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides for the sweep")
    return p


def _ids(text: str) -> tuple[str, ...]:
    return tuple(part.strip() for part in text.split(",") if part.strip())


def train_command(experiment: str, budget: str, overrides: Sequence[str] = ()) -> list[str]:
    """The Hydra multirun that trains every run of `experiment` at `budget`."""
    return [
        sys.executable,
        "-m",
        "phbench.train",
        "-m",
        f"experiment={experiment}",
        f"budget={budget}",
        *overrides,
    ]


def run_sweep(args: argparse.Namespace) -> None:
    """Launch the sweep unless --no-run; a failed sweep stops the script before aggregation."""
    if args.no_run:
        return
    command = train_command(args.experiment, args.budget, args.overrides)
    print("+", " ".join(command), flush=True)
    subprocess.run(command, check=True)


def load(args: argparse.Namespace) -> list[RunRecord]:
    """Run records of the experiment; writes its score files as a side effect."""
    runs = aggregate.load_runs(args.runs_root, args.experiment)
    scores = aggregate.collect_scores(args.runs_root, args.experiment)
    scores = scores[scores["budget"] == args.budget]
    if len(scores):
        for path in aggregate.write_scores(scores, args.scores_dir, args.experiment):
            print(f"scores: {path}")
    return runs


def reference(args: argparse.Namespace) -> dict:
    """The paper's numbers, or {} with --reference none."""
    if str(args.reference).lower() == "none":
        return {}
    return aggregate.load_reference(args.reference)


def options(args: argparse.Namespace, methods: Sequence[str] | None) -> dict:
    """Keyword arguments of an aggregate builder from --methods/--tasks (defaults: the paper's)."""
    out = {"tasks": args.tasks or aggregate.PAPER_TASKS}
    if methods is not None:
        out["methods"] = args.methods or methods
    return out


def write_tables(args: argparse.Namespace, built: Sequence[TableData]) -> list[Path]:
    """Write each table's CSV and LaTeX and report its missing cells."""
    out = args.out or Path("results/tables")
    paths = []
    for data in built:
        paths += tables.write_table(data, out)
        missing = ", ".join(f"{r}/{c}" for r, c in data.missing) or "none"
        print(f"{data.name}: budget {data.budget}; missing cells: {missing}")
    for path in paths:
        print(f"wrote {path}")
    return paths
