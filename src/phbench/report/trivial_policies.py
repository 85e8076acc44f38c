"""Returns of two policies that learn nothing, per task: `results/trivial_policies/<task>.csv`.

`random` draws uniform actions in [-1, 1], `zero` sends 0 at every step (what an untrained
actor executes in evaluation). `reproduce/trivial_policies.py <task> --write` writes a task's
file; the learning curves draw both means as horizontal lines, and a method's return is read
against them. One row per episode: `task, policy, episode, return`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from phbench.rundir.records import atomic_write_text

POLICIES_DIR = Path("results/trivial_policies")
COLUMNS = ("task", "policy", "episode", "return")
# The policies (measured by reproduce/trivial_policies.py), with the label tables print.
POLICIES = {"random": "random actions", "zero": "zero action"}


def returns_path(folder: Path | str, task: str) -> Path:
    return Path(folder) / f"{task}.csv"


def write_returns(folder: Path | str, task: str, returns: Mapping[str, np.ndarray]) -> Path:
    """Write `returns[policy]` (episodes,) of one task atomically; returns the path."""
    frame = pd.DataFrame(
        [
            (task, policy, episode, float(value))
            for policy, values in returns.items()
            for episode, value in enumerate(values)
        ],
        columns=COLUMNS,
    )
    path = returns_path(folder, task)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, frame.to_csv(index=False, float_format="%.6g"))
    return path


def returns_of(frame: pd.DataFrame, task: str, policy: str) -> np.ndarray:
    """(episodes,) returns of `policy` on `task` in a `load_returns` frame; empty where the
    policy was not measured there."""
    rows = (frame["task"] == task) & (frame["policy"] == policy)
    return frame.loc[rows, "return"].to_numpy(np.float64)


def load_returns(folder: Path | str | None, tasks: Sequence[str]) -> pd.DataFrame:
    """The rows of the tasks that have a file (an empty frame with `COLUMNS` if none does)."""
    frames = [
        pd.read_csv(path)
        for task in tasks
        if folder is not None and (path := returns_path(folder, task)).exists()
    ]
    if not frames:
        return pd.DataFrame(columns=list(COLUMNS))
    return pd.concat(frames, ignore_index=True)
