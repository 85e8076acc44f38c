"""PH-Dreamer's stage 2 as it happened: multipliers, constraints, the policy and its gradients.

    python reproduce/stage2_traces.py results/runs/cpu_study/ph_dreamer/walker_stand/seed0 [...]

Reads a PH run's `train.csv` (or the `train.csv.gz` that its committed scores folder keeps: the
stage, constraint, actor-critic and episode-return columns) and prints, at the last update
before stage 2, the end of the calibration period, and every quarter of the constrained phase:
the multipliers, the
constraints (`c_*` on the policy mean, which they act on; `c_*_sample` on a policy sample),
their normalised violations, the policy's mean std, the constraint term's and the policy loss's
gradient norms on the actor and their cosine, and the imagined beside the real training-episode
return (the real one is the last finished episode's). A run without stage-2 rows says so.

A run of another method (no stage column, e.g. R2-Dreamer) is read over the same frames: the
last update before `--stage2-fraction` of its env-frame budget (summary.json), then every
quarter of the updates after it, with the columns it has (policy std, imagined and episode
returns): what the same span of training does without a stage 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

C = "train/constraints/"
COLUMNS = {  # printed name -> train.csv column
    "lambda_e": C + "lambda_energy",
    "lambda_s": C + "lambda_smooth",
    "c_e(mean)": C + "c_energy",
    "c_e(sample)": C + "c_energy_sample",
    "c_s(mean)": C + "c_smooth",
    "c_s(sample)": C + "c_smooth_sample",
    "viol_e": C + "margin_energy",
    "viol_s": C + "margin_smooth",
    "action_std": "train/ac/action_std",
    "|g_constraint|": C + "grad_norm_constraint",
    "|g_policy|": C + "grad_norm_policy",
    "cosine": C + "grad_cosine",
    "imag_return": "train/ac/imag_return",
    "episode_return": "train/episode_return",
}


def traces(
    train: pd.DataFrame, window: int = 50, stage2_frames: float | None = None
) -> pd.DataFrame:
    """One row per landmark: means over the `window` updates ending there (episode returns:
    the last finished episode's). `stage2_frames`: where the landmarks of a run without a
    stage column begin."""
    if "train/ph/stage" not in train:
        if stage2_frames is None:
            raise ValueError("no stage column and no stage-2 frame given")
        updates = train.dropna(subset=["train/ac/action_std"]).reset_index(drop=True)
        after = updates.index[updates["env_frames"] >= stage2_frames]
        if len(after) == 0:
            raise ValueError(f"no updates after env frame {stage2_frames:.0f}")
        first, last = int(after[0]), int(after[-1])
        landmarks = {f"before {stage2_frames:.0f} frames": first - 1}
        for quarter in (1, 2, 3, 4):
            landmarks[f"after {quarter}/4"] = first + (last - first) * quarter // 4
        return landmark_rows(train, updates, landmarks, window)
    updates = train.dropna(subset=["train/ph/stage"]).reset_index(drop=True)
    stage2 = updates.index[updates["train/ph/stage"] == 2]
    if len(stage2) == 0:
        raise ValueError("no stage-2 updates in this run's train.csv")
    start = int(stage2[0])
    constrained = updates.index[
        (updates["train/ph/stage"] == 2) & (updates[C + "calibrating"] == 0)
    ]
    landmarks = {"before stage 2": start - 1}
    if len(constrained):
        first, last = int(constrained[0]), int(constrained[-1])
        landmarks["end of calibration"] = first
        for quarter in (1, 2, 3, 4):
            landmarks[f"constrained {quarter}/4"] = first + (last - first) * quarter // 4
    return landmark_rows(train, updates, landmarks, window)


def landmark_rows(
    train: pd.DataFrame, updates: pd.DataFrame, landmarks: dict[str, int], window: int
) -> pd.DataFrame:
    episodes = train.dropna(subset=["train/episode_return"])
    rows = []
    for name, index in landmarks.items():
        chunk = updates.iloc[max(0, index - window + 1) : index + 1]
        frames = float(updates["env_frames"].iloc[index])
        row = {"landmark": name, "env_frames": int(frames)}
        for label, column in COLUMNS.items():
            if column == "train/episode_return":
                done = episodes[episodes["env_frames"] <= frames]["train/episode_return"]
                row[label] = float(done.iloc[-1]) if len(done) else float("nan")
            elif column in chunk:
                row[label] = float(chunk[column].mean())
        rows.append(row)
    return pd.DataFrame(rows).set_index("landmark")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="PH run folders or their scores folders")
    parser.add_argument("--window", type=int, default=50, help="updates averaged per landmark")
    parser.add_argument(
        "--stage2-fraction",
        type=float,
        default=0.8,
        help="runs without a stage column: landmarks from this fraction of the budget",
    )
    args = parser.parse_args()
    status = 0
    for run in args.runs:
        path = next((run / n for n in ("train.csv", "train.csv.gz") if (run / n).exists()), None)
        if path is None:
            print(f"{run}: no train.csv or train.csv.gz", file=sys.stderr)
            status = 1
            continue
        summary = run / "summary.json"
        frames = json.loads(summary.read_text())["env_frames"] if summary.exists() else None
        try:
            table = traces(
                pd.read_csv(path, low_memory=False),
                args.window,
                None if frames is None else args.stage2_fraction * frames,
            )
        except ValueError as error:
            print(f"{run}: {error}", file=sys.stderr)
            status = 1
            continue
        print(f"# {run}")
        with pd.option_context("display.width", 250, "display.max_columns", 40):
            print(table.to_string(float_format=lambda x: f"{x:.4g}"))
    sys.exit(status)


if __name__ == "__main__":
    main()
