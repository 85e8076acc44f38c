"""HRSSM's posterior against its prior, official code beside phbench's (docs/methods/hrssm.md).

    python reproduce/hrssm_collapse.py                        # the card's table, as Markdown
    python reproduce/hrssm_collapse.py --run results/runs/hrssm_check/hrssm/walker_stand/seed0

Reads the per-update rows kept in results/analysis/hrssm_collapse/ (`official_hrssm_seed0.csv`,
logged by bit1029public/HRSSM; `phbench_hrssm_seed0.csv`, phbench's train.csv columns). With
--run, first rewrites phbench's file from that run folder's train.csv. Prints, per range of
updates, each run's mean raw KL, clipped KL loss, reward, latent-reconstruction and SimSR
losses, and the share of updates whose raw KL is below kl_free = 1 nat.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from phbench.rundir.records import atomic_write_text

FOLDER = Path("results/analysis/hrssm_collapse")
OFFICIAL = FOLDER / "official_hrssm_seed0.csv"
OURS = FOLDER / "phbench_hrssm_seed0.csv"
KL_FREE = 1.0
# phbench train.csv columns -> the official log's names
COLUMNS = {
    "train/wm/kl_raw": "kl",
    "train/loss/dyn": "dyn_loss",
    "train/loss/reward": "reward_loss",
    "train/loss/mbr": "mbr_loss",
    "train/loss/simsr": "simsr_loss",
}
KEPT = ["step", "env_frames", *COLUMNS, "train/loss/rep"]


def ours_from_run(run_dir: Path) -> None:
    rows = pd.read_csv(run_dir / "train.csv").dropna(subset=["train/wm/kl_raw"])
    atomic_write_text(OURS, rows[KEPT].to_csv(index=False, float_format="%.6g"))


def per_update(path: Path, official: bool) -> pd.DataFrame:
    """One row per update, numbered from 0, with the official log's column names."""
    frame = pd.read_csv(path)
    if official:
        frame = frame.rename(columns={"update_count": "update"})
        frame["update"] -= 1
    else:
        frame = frame.rename(columns=COLUMNS).rename(columns={"step": "update"})
    return frame[["update", *COLUMNS.values()]]


def table(edges: list[int]) -> str:
    runs = {"official": per_update(OFFICIAL, True), "phbench": per_update(OURS, False)}
    header = ["updates"] + [f"{run} {c}" for run in runs for c in (*COLUMNS.values(), "KL<1")]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for low, high in zip(edges[:-1], edges[1:], strict=True):
        cells = [f"{low}-{high}"]
        for frame in runs.values():
            part = frame[(frame["update"] >= low) & (frame["update"] < high)]
            if part.empty:
                cells += ["(not run)"] + [""] * len(COLUMNS)
                continue
            cells += [f"{part[c].mean():.3f}" for c in COLUMNS.values()]
            cells.append(f"{(part['kl'] < KL_FREE).mean():.0%}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> str:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, help="phbench's HRSSM run folder to take the rows from")
    p.add_argument("--edges", default="0,100,250,500,868,1000", help="update ranges")
    args = p.parse_args(argv)
    if args.run is not None:
        ours_from_run(args.run)
    text = table([int(e) for e in args.edges.split(",")])
    print(text)
    return text


if __name__ == "__main__":
    main()
