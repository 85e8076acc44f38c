"""Write the compact scores of complete runs into results/scores (the files to commit).

python reproduce/scores.py results/runs/cpu_study        # every complete run of the folder
python reproduce/scores.py results/runs/cpu_study/r2dreamer/walker_stand/seed0

A run folder is written to ``<scores-dir>/<experiment>/<budget>/<method>/<task>/seed<k>/``
(score.json, evaluations.csv, probes.npz: see phbench.rundir.scores; with manifest.json,
summary.json and train.csv.gz, the run's behaviour columns); incomplete runs are skipped. Runs
that completed before compact scores existed convert the same way.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phbench.rundir import export, records


def main(argv: list[str] | None = None) -> list[Path]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+", help="runs folders or run folders")
    p.add_argument("--scores-dir", type=Path, default=Path("results/scores"))
    args = p.parse_args(argv)
    written: list[Path] = []
    try:
        for path in args.runs:
            if records.is_complete(path):
                written.append(export.export_run(path, args.scores_dir))
            elif not path.is_dir():
                raise records.RecordError(path, "no such folder")
            else:
                written += export.export_runs(path, args.scores_dir)
    except records.RecordError as error:
        print(f"scores.py: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    for folder in written:
        size = sum(f.stat().st_size for f in folder.iterdir())
        print(f"{folder} ({size / 1024:.0f} KB)")
    if not written:
        print("no complete run found", file=sys.stderr)
    return written


if __name__ == "__main__":
    main()
