"""Is the energy model's action gradient physical? (phbench.metrics.action_gradient)

    python reproduce/action_gradient.py PARENT --kept 16000 --out FILE.csv

Along --episodes episodes of the run's policy (its pair kept at --kept frames, else its
last.ckpt), every --every agent steps: MuJoCo's energy change under +/- delta on each action
dim against the energy model's grad_a Hhat, |a|^2's gradient and a random direction. Writes one
row per (state, action dim) and prints the summary per predictor.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from phbench.loop import KEPT_CHECKPOINT, kept_pair_dir
from phbench.metrics import action_gradient
from phbench.probes import load_run
from phbench.rundir import records


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--kept", type=int, help="the run's pair kept at this many env frames")
    p.add_argument("--episodes", type=int, default=action_gradient.EPISODES)
    p.add_argument("--every", type=int, default=action_gradient.EVERY)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--threads", type=int, default=1)
    return p


def main(argv: list[str] | None = None) -> Path:
    args = parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    ckpt = None if args.kept is None else kept_pair_dir(args.run, args.kept) / KEPT_CHECKPOINT
    loaded = load_run(args.run, checkpoint=ckpt)
    try:
        rows = action_gradient.measure(loaded.agent, loaded.env, args.episodes, args.every)
    finally:
        loaded.env.close()
    records.atomic_write_text(args.out, rows.to_csv(index=False, float_format="%.6g"))
    print(action_gradient.summarize(rows).to_string(index=False))
    return args.out


if __name__ == "__main__":
    main()
