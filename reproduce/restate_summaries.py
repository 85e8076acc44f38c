"""Bring committed score folders' summary.json to the current record format, in place.

    python reproduce/restate_summaries.py results/scores        # every score folder below
    python reproduce/restate_summaries.py --check results/scores

Two things change, both derived from the folder's own files:

- `final_return_std` becomes the sample std (ddof 1) of the final evaluation's episode returns
  in evaluations.csv (runs trained before the switch wrote the population std, ddof 0);
- `experiment` becomes the experiment folder the score is filed under (a run trained for one
  experiment and filed under another says where it is counted; its manifest keeps where it ran).

score.json's `experiment` follows, and a diagnostics.json that measured the old summary is
re-pointed at the new one (`summary_sha256`): the run it measured is the same. Writes are atomic;
`--check` only lists the folders that would change (exit 1 if any).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from phbench.rundir import reading, records, scores


def restated(folder: Path) -> dict[str, bytes]:
    """The files of one score folder that change, with their new bytes."""
    summary_path = folder / records.SUMMARY_FILE
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    rows = reading.read_eval(folder / scores.EVAL_FILE)
    final = rows[rows["env_frames"] == rows["env_frames"].max()]["return"].to_numpy()
    experiment = folder.parents[3].name  # <scores>/<experiment>/<budget>/<method>/<task>/seed<k>
    new = dict(summary)
    new["final_return_std"] = float(np.std(final, ddof=1)) if len(final) > 1 else 0.0
    new["experiment"] = experiment
    out: dict[str, bytes] = {}
    if new != summary:
        text = json.dumps(new, indent=2, sort_keys=True, default=str) + "\n"
        out[records.SUMMARY_FILE] = text.encode("utf-8")
    score_path = folder / scores.SCORE_FILE
    score = json.loads(score_path.read_text(encoding="utf-8"))
    if score.get("experiment") != experiment:
        score["experiment"] = experiment
        out[scores.SCORE_FILE] = (json.dumps(score, indent=1, sort_keys=True) + "\n").encode()
    diagnostics = folder / records.DIAGNOSTICS_FILE
    if records.SUMMARY_FILE in out and diagnostics.exists():
        content = json.loads(diagnostics.read_text(encoding="utf-8"))
        if content.get("summary_sha256") == reading.summary_sha256(folder):
            import hashlib

            content["summary_sha256"] = hashlib.sha256(out[records.SUMMARY_FILE]).hexdigest()
            text = json.dumps(content, indent=2, sort_keys=True, default=str) + "\n"
            out[records.DIAGNOSTICS_FILE] = text.encode("utf-8")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("roots", type=Path, nargs="+")
    p.add_argument("--check", action="store_true")
    args = p.parse_args(argv)
    changed = 0
    for root in args.roots:
        for score_file in sorted(root.rglob(scores.SCORE_FILE)):
            folder = score_file.parent
            if not (folder / records.SUMMARY_FILE).exists():
                continue
            files = restated(folder)
            if not files:
                continue
            changed += 1
            print(f"{folder}: {', '.join(sorted(files))}")
            if not args.check:
                for name, data in files.items():
                    records.atomic_write_bytes(folder / name, data)
    return 1 if args.check and changed else 0


if __name__ == "__main__":
    sys.exit(main())
