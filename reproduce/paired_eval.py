"""Evaluate runs on the same start states with the same noise (phbench.paired_eval).

    python reproduce/paired_eval.py RUN [RUN ...] --out-dir DIR              # each run's last.ckpt
    python reproduce/paired_eval.py PARENT --kept 16000 --out-dir DIR        # a kept pair
    python reproduce/paired_eval.py RUN --episodes 20 --out FILE.csv         # one run, one file

Every run is evaluated over --episodes episodes (episode e: env seed PAIRED_ENV_SEED + e, torch
seed PAIRED_TORCH_SEED + e), acting with its policy mean; one CSV per run (`--out-dir`: named
after the run folder) with one row per episode. Runs of different tasks are refused, naming
them. A file is written atomically once all of its run's episodes are done.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from phbench import paired_eval
from phbench.loop import KEPT_CHECKPOINT, kept_pair_dir
from phbench.rundir import records


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+", help="run folders")
    p.add_argument("--kept", type=int, help="evaluate each run's pair kept at this many frames")
    p.add_argument("--episodes", type=int, default=paired_eval.EPISODES)
    out = p.add_mutually_exclusive_group(required=True)
    out.add_argument("--out", type=Path, help="the CSV of the one run given")
    out.add_argument("--out-dir", type=Path, help="one <run folder name>.csv per run")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    return p


def checkpoint(run: Path, kept: int | None) -> Path:
    path = (
        run / records.CHECKPOINT_FILE
        if kept is None
        else kept_pair_dir(run, kept) / KEPT_CHECKPOINT
    )
    if not path.is_file():
        raise SystemExit(f"paired_eval.py: {path} does not exist")
    return path


def main(argv: list[str] | None = None) -> list[Path]:
    args = parser().parse_args(argv)
    if args.out is not None and len(args.runs) != 1:
        raise SystemExit("paired_eval.py: --out takes one run; use --out-dir for several")
    if args.episodes < 1:
        raise SystemExit(f"paired_eval.py: --episodes={args.episodes} (valid: an integer >= 1)")
    torch.set_num_threads(args.threads)
    try:
        paired_eval.check_same_task(args.runs)
    except (paired_eval.PairedEvalError, FileNotFoundError) as error:
        print(f"paired_eval.py: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    written = []
    for run in args.runs:
        rows = paired_eval.evaluate(run, checkpoint(run, args.kept), args.episodes)
        path = args.out or args.out_dir / f"{run.name}.csv"
        records.atomic_write_text(path, rows.to_csv(index=False))
        print(f"{path}: return {rows['return'].mean():.1f} over {len(rows)} episodes")
        written.append(path)
    return written


if __name__ == "__main__":
    main()
