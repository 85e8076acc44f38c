"""The cpu study's second task: the pilot task a learner beats a random policy on by the most.

The pilot (`configs/experiment/cpu_pilot.yaml`) trains one R2-Dreamer seed per candidate task at
budget=cpu. Each task's multiple is the run's final return (the mean over its final evaluation's
episodes) divided by the random policy's mean return on the same task
(`results/trivial_policies/<task>.csv`, same env wrapper). The task with the largest multiple is
chosen if that multiple is at least `MIN_MULTIPLE`; otherwise none is. A task whose random policy
scores 0 or less on average has no multiple (it would be infinite or meaningless), so it is never
chosen; nor is a task without a complete run or without trivial-policy returns.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pandas as pd

from phbench.metrics import returns
from phbench.report.selection import Selection
from phbench.report.trivial_policies import returns_of

MIN_MULTIPLE = 2.0
COLUMNS = (
    "task",
    "method",
    "seed",
    "env_frames",
    "final_return",
    "final_std",
    "episodes",
    "random_return",
    "zero_return",
    "multiple",
    "chosen",
)


def _policy_mean(policy_returns: pd.DataFrame, task: str, policy: str) -> float:
    values = returns_of(policy_returns, task, policy)
    return float(values.mean()) if values.size else math.nan


def pilot_table(
    chosen: Selection, policy_returns: pd.DataFrame, tasks: Sequence[str], method: str = "r2dreamer"
) -> pd.DataFrame:
    """One row per task (in `tasks` order) with the first seed of `method` there; `chosen` is
    True on the row of the second task, if any (`choice`). NaN where a number is missing."""
    rows = []
    for task in tasks:
        runs = chosen.runs(method, task)
        row = dict.fromkeys(COLUMNS, math.nan) | {"task": task, "method": method}
        if runs:
            run = runs[0]
            final = returns.final_returns(run.eval).iloc[0]  # the run's final evaluation
            episodes = run.eval.loc[run.eval["env_frames"] == final["env_frames"], "return"]
            row |= {
                "seed": run.seed,
                "env_frames": int(final["env_frames"]),
                "final_return": float(final["final_return"]),
                # the sample std, as the README's tables give it (final_returns' is ddof 0)
                "final_std": float(episodes.std(ddof=1)) if len(episodes) > 1 else math.nan,
                "episodes": int(final["episodes"]),
            }
        row["random_return"] = _policy_mean(policy_returns, task, "random")
        row["zero_return"] = _policy_mean(policy_returns, task, "zero")
        if row["random_return"] > 0 and not math.isnan(row["final_return"]):
            row["multiple"] = row["final_return"] / row["random_return"]
        rows.append(row)
    table = pd.DataFrame(rows, columns=list(COLUMNS))
    table["chosen"] = table["task"] == choice(table)
    return table


def to_csv(table: pd.DataFrame) -> str:
    """pilot.csv's text: six significant digits, so a rebuild from the scores is byte-equal."""
    return table.to_csv(index=False, float_format="%.6g")


def choice(table: pd.DataFrame) -> str | None:
    """The task of the largest multiple if it is at least MIN_MULTIPLE, else None."""
    candidates = table.dropna(subset=["multiple"])
    if candidates.empty:
        return None
    best = candidates.loc[candidates["multiple"].idxmax()]
    return str(best["task"]) if best["multiple"] >= MIN_MULTIPLE else None


def decision(table: pd.DataFrame) -> str:
    """One sentence: which task joins the study, or why none does."""
    task = choice(table)
    measured = table.dropna(subset=["multiple"])
    missing = [str(t) for t in table.loc[table["multiple"].isna(), "task"]]
    gaps = f" (no multiple for {', '.join(missing)})" if missing else ""
    if task is not None:
        multiple = float(table.loc[table["task"] == task, "multiple"].iloc[0])
        return f"second task: {task} (final return {multiple:.2f}x random's){gaps}"
    if measured.empty:
        return f"second task: none yet, no task has a multiple{gaps}"
    best = measured.loc[measured["multiple"].idxmax()]
    return (
        f"second task: none, the largest multiple is {best['multiple']:.2f}x random's "
        f"({best['task']}), below {MIN_MULTIPLE:g}x{gaps}"
    )


def markdown(table: pd.DataFrame) -> str:
    """The table as markdown, for the console and the closing note."""

    def number(value: float, digits: int = 1) -> str:
        return "" if pd.isna(value) else f"{value:.{digits}f}"

    lines = [
        "| task | final return | episodes | random policy | zero action | multiple of random |",
        "|---|---|---|---|---|---|",
    ]
    for row in table.itertuples():
        spread = f" ± {number(row.final_std)}" if not pd.isna(row.final_std) else ""
        final = f"{number(row.final_return)}{spread}" if not pd.isna(row.final_return) else "--"
        episodes = "" if pd.isna(row.episodes) else str(int(row.episodes))
        mark = " (chosen)" if row.chosen else ""
        lines.append(
            f"| {row.task} | {final} | {episodes} | {number(row.random_return)} | "
            f"{number(row.zero_return)} | {number(row.multiple, 2) or '--'}{mark} |"
        )
    return "\n".join(lines)
