"""Every table and figure from the records: complete runs are exported to compact scores, then
the tables and figures are built from the scores alone (no training).

python reproduce/report.py                          # every experiment folder with scores or runs
python reproduce/report.py --experiment cpu_study   # one (a config name or a runs folder name)
python reproduce/report.py --experiment table1 --budget paper --seeds 0-2

Writes results/tables/<experiment_name>/<budget>/*.csv|tex|md and
results/figures/<experiment_name>/<budget>/*.png|pdf. Nothing to build from, several budgets
without --budget, duplicate runs, or a table that would hold fewer numbers than the file it
replaces: one line on stderr, exit status 1, nothing written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phbench import paths
from phbench.report import artefacts, catalog
from phbench.report.selection import SelectionError
from phbench.rundir import records, scores
from phbench.seeds import seeds_argument


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", default=None, help="experiment config or runs folder name")
    p.add_argument("--budget", default=None, help="default: the one the scores hold")
    p.add_argument(
        "--seeds", type=seeds_argument, help="e.g. 0,1 or 0-4 or 0-2,5: only these are loaded"
    )
    p.add_argument("--runs-root", type=Path, default=paths.RUNS_ROOT)
    p.add_argument("--scores-dir", type=Path, default=paths.SCORES_ROOT)
    p.add_argument("--tables-dir", type=Path, default=paths.TABLES_ROOT)
    p.add_argument("--figures-dir", type=Path, default=paths.FIGURES_ROOT)
    p.add_argument("--reference", type=Path, default=artefacts.REFERENCE_DIR)
    p.add_argument("--force", action="store_true", help="replace tables holding more numbers")
    return p


def folders(args: argparse.Namespace) -> list[str]:
    """Experiment folders to report: the one asked for, else every one with scores or runs."""
    if args.experiment:
        if args.experiment in catalog.experiment_names():
            return [catalog.experiment(args.experiment).experiment_name]
        return [args.experiment]
    found = set()
    for root, has in ((args.scores_dir, scores.SCORE_FILE), (args.runs_root, records.SUMMARY_FILE)):
        if Path(root).is_dir():
            found |= {p.name for p in Path(root).iterdir() if p.is_dir() and any(p.rglob(has))}
    # A paired experiment's folder has its own tables (reproduce/paired.py --report).
    paired = {
        e.experiment_name for n in catalog.experiment_names() if (e := catalog.experiment(n)).paired
    }
    found -= paired
    if not found:
        raise SelectionError(
            f"no compact scores in {args.scores_dir} and no complete run in {args.runs_root}: "
            "nothing written"
        )
    return sorted(found)


def main(argv: list[str] | None = None) -> list[Path]:
    args = parser().parse_args(argv)
    loaded = list(args.seeds) if args.seeds else None
    reference = None if str(args.reference).lower() == "none" else args.reference
    paths: list[Path] = []
    try:
        for name in folders(args):
            written = artefacts.report(
                name,
                args.budget,
                loaded,
                args.runs_root,
                args.scores_dir,
                args.tables_dir,
                args.figures_dir,
                reference,
                args.force,
            )
            for path in written:
                print(f"wrote {path}")
            paths += written
    except (SelectionError, records.RecordError, artefacts.EmptierTable) as error:
        print(f"report.py: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    return paths


if __name__ == "__main__":
    main()
