"""Refresh the copies of committed tables in README.md (`phbench.report.readme`).

python reproduce/readme_tables.py           # rewrite every <!-- table: ... --> block
python reproduce/readme_tables.py --check   # exit 1 naming the blocks that differ

Run after `make tables-from-records`: each block holds the rows of the results/tables file it
names, so the README shows what the committed scores give.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phbench.report import readme
from phbench.rundir import records

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--readme", type=Path, default=REPO / "README.md")
    p.add_argument("--root", type=Path, default=REPO, help="where the blocks' paths start")
    p.add_argument("--check", action="store_true", help="only report stale blocks")
    args = p.parse_args(argv)
    try:
        text = args.readme.read_text(encoding="utf-8")
        if args.check:
            if outdated := readme.stale(text, args.root):
                print(
                    f"readme_tables.py: stale in {args.readme}: {', '.join(outdated)} "
                    "(python reproduce/readme_tables.py refreshes them)"
                )
                return 1
            return 0
        refreshed = readme.refresh(text, args.root)
    except (OSError, readme.ReadmeError) as error:
        print(f"readme_tables.py: {args.readme}: {error}", file=sys.stderr)
        return 1
    if refreshed != text:
        records.atomic_write_text(args.readme, refreshed)
        print(f"refreshed {args.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
