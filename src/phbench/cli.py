"""phbench-status: what a run folder or an experiment holds, in a few lines.

    phbench-status results/runs/cpu_study/r2dreamer/walker_stand/seed0   # one run
    phbench-status cpu_study                                           # every run of an experiment
    phbench-status results/runs/cpu_study                              # the same, by path

For each run: what it is (method, task, seed, budget; for a fork of a kept pair its arm, fork
seed and the frame it forked at), its state (`phbench.rundir.state`: complete, checkpointed,
checkpoint unreadable or no checkpoint; and while a live process holds its run.lock, "training
now" with that process), env frames reached out of the budget, updates, the last evaluation
(frame, mean return over its episodes) and where the experiment's tables are. Reads the records
only (no torch, no lock taken, nothing written), so it is safe beside runs in progress.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from phbench.paths import RUNS_ROOT
from phbench.rundir import state
from phbench.rundir.reading import find_runs, read_eval
from phbench.rundir.records import (
    EVAL_FILE,
    HYDRA_CONFIG,
    TRAIN_FILE,
    RecordError,
    is_complete,
    read_summary,
)


@dataclass
class RunReport:
    """One run folder's state as the report shows it."""

    path: Path
    method: str
    task: str
    seed: str
    budget: str
    experiment: str
    state: state.RunState
    frames: int | None
    budget_frames: int | None
    updates: int | None
    eval_frames: int | None
    eval_return: float | None
    eval_episodes: int
    fork: dict = field(default_factory=dict)  # a fork's config node (parent, frames, arm, seed)
    warning: str | None = None  # e.g. a collapsed posterior (phbench.metrics.collapse)


def _config(run_dir: Path) -> dict:
    path = run_dir / HYDRA_CONFIG
    if not path.exists():
        return {}
    from omegaconf import OmegaConf

    try:
        return OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    except Exception:  # noqa: BLE001 - an unreadable config only loses the labels
        return {}


def _summary(run_dir: Path) -> dict:
    try:
        return read_summary(run_dir)
    except RecordError:
        return {}


def _train_progress(run_dir: Path) -> tuple[int | None, int | None]:
    """(env frames, updates) of the last row of train.csv, or None where unknown."""
    path = run_dir / TRAIN_FILE
    if not path.exists():
        return None, None
    try:
        frame = pd.read_csv(path, usecols=lambda c: c in ("env_frames", "train/loss/policy"))
    except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        return None, None
    frames = frame["env_frames"].dropna() if "env_frames" in frame else pd.Series(dtype=float)
    updates = frame["train/loss/policy"].notna().sum() if "train/loss/policy" in frame else None
    return (int(frames.iloc[-1]) if len(frames) else None), (
        int(updates) if updates is not None else None
    )


def _collapse(run_dir: Path, config: dict) -> str | None:
    """`collapse.collapse_line` of the run's train.csv (None without the raw KL column)."""
    from phbench.metrics import collapse

    path = run_dir / TRAIN_FILE
    if not path.exists():
        return None
    try:
        frame = pd.read_csv(path, usecols=lambda c: c == collapse.RAW_KL)
    except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        return None
    return collapse.collapse_line(frame, float(config.get("kl_free", 1.0)))


def fork_label(fork: dict) -> str:
    """What tells a fork from its siblings in a table: arm, fork seed, the frame it forked at."""
    if not fork:
        return "-"
    return f"{fork.get('arm', '?')} fork_seed{fork.get('seed', '?')} at {fork.get('frames', '?')}"


def read_run(run_dir: Path) -> RunReport:
    """Read one run folder's records into a `RunReport` (an unreadable eval.csv is a warning)."""
    run_dir = Path(run_dir)
    config = _config(run_dir)
    method = config.get("method", {}).get("name") or run_dir.parent.parent.name
    task = config.get("env", {}).get("task") or run_dir.parent.name
    budget = config.get("budget", {})
    seed = str(config.get("seed", run_dir.name.removeprefix("seed")))
    eval_frames = eval_return = None
    episodes = 0
    warnings = []
    try:
        evals = read_eval(run_dir / EVAL_FILE)
        if len(evals):
            eval_frames = int(evals["env_frames"].max())
            last = evals[evals["env_frames"] == eval_frames]
            eval_return, episodes = float(last["return"].mean()), len(last)
    except RecordError as error:
        warnings.append(f"eval.csv unreadable ({error})")
    frames, updates = _train_progress(run_dir)
    found = state.of_run(run_dir, counters=False)  # no torch: safe and quick beside training
    if is_complete(run_dir):
        summary = _summary(run_dir)
        frames, updates = summary.get("env_frames", frames), summary.get("updates", updates)
    if collapsed := _collapse(run_dir, config):
        warnings.append(collapsed)
    return RunReport(
        path=run_dir,
        method=str(method),
        task=str(task),
        seed=seed,
        budget=str(budget.get("name", "?")),
        experiment=str(config.get("experiment_name", run_dir.parents[2].name)),
        state=found,
        frames=frames,
        budget_frames=budget.get("env_frames"),
        updates=updates,
        eval_frames=eval_frames,
        eval_return=eval_return,
        eval_episodes=episodes,
        fork=dict(config.get("fork") or {}),
        warning="; ".join(warnings) or None,
    )


def tables_dir(run_dir: Path, experiment: str, budget: str) -> Path:
    """``<results>/tables/<experiment>/<budget>`` for a run below ``<results>/runs/``
    (the layout reproduce/ writes); the current folder's results/ otherwise."""
    for parent in Path(run_dir).resolve().parents:
        if parent.name == "runs":
            return parent.parent / "tables" / experiment / budget
    return Path("results") / "tables" / experiment / budget


def tables_line(folder: Path) -> str:
    if not folder.is_dir():
        return f"{folder} (no tables yet: reproduce/*.py or make table1|table2|... write them)"
    names = sorted(p.name for p in folder.iterdir() if p.suffix in (".csv", ".tex"))
    return f"{folder} ({', '.join(names) if names else 'empty'})"


def _count(value: int | None, total: int | None = None) -> str:
    if value is None:
        return "?"
    if not total:
        return str(value)
    return f"{value} / {total} ({100 * value / total:.0f}%)"


def fork_text(fork: dict) -> str:
    return (
        f"arm {fork.get('arm', '?')}, fork seed {fork.get('seed', '?')}, from the pair its parent "
        f"kept at {fork.get('frames', '?')} env frames ({fork.get('parent', '?')})"
    )


def format_run(run: RunReport) -> str:
    last = "none yet"
    if run.eval_frames is not None:
        last = (
            f"at {run.eval_frames} frames: mean return {run.eval_return:.1f} "
            f"over {run.eval_episodes} episode{'s' if run.eval_episodes != 1 else ''}"
        )
    lines = [
        ("run", str(run.path)),
        ("identity", f"{run.method} on {run.task}, seed {run.seed}, budget {run.budget}"),
        *([("fork", fork_text(run.fork))] if run.fork else []),
        ("state", run.state.text()),
        ("frames", _count(run.frames, run.budget_frames)),
        ("updates", _count(run.updates)),
        ("last eval", last),
        ("tables", tables_line(tables_dir(run.path, run.experiment, run.budget))),
    ]
    if run.warning:
        lines.insert(3, ("warning", run.warning))
    return "\n".join(f"{key:<10} {value}" for key, value in lines)


def format_experiment(root: Path, runs: list[RunReport]) -> str:
    rows = pd.DataFrame(
        {
            "method": [r.method for r in runs],
            "task": [r.task for r in runs],
            "seed": [r.seed for r in runs],
            "budget": [r.budget for r in runs],
            "fork": [fork_label(r.fork) for r in runs],
            "state": [r.state.text() for r in runs],
            "frames": [_count(r.frames, r.budget_frames) for r in runs],
            "updates": [_count(r.updates) for r in runs],
            "eval_frames": [_count(r.eval_frames) for r in runs],
            "eval_return": ["?" if r.eval_return is None else f"{r.eval_return:.1f}" for r in runs],
        }
    )
    if not any(r.fork for r in runs):
        rows = rows.drop(columns="fork")
    counts = state.counts_text((r.state.state for r in runs), sum(r.state.training for r in runs))
    lines = [f"experiment {root}: {len(runs)} runs ({counts})", rows.to_string(index=False)]
    lines += [f"warning: {r.method}/{r.task}/seed{r.seed}: {r.warning}" for r in runs if r.warning]
    for experiment, budget in sorted({(r.experiment, r.budget) for r in runs}):
        folder = tables_dir(runs[0].path, experiment, budget)
        lines.append(f"tables ({experiment}, {budget}): {tables_line(folder)}")
    return "\n".join(lines)


def resolve(target: str, runs_root: Path) -> Path:
    """The folder `target` names: a path, or an experiment name below `runs_root`."""
    path = Path(target)
    if path.is_dir():
        return path
    if (runs_root / target).is_dir():
        return runs_root / target
    experiments = (
        sorted(p.name for p in runs_root.iterdir() if p.is_dir()) if runs_root.is_dir() else []
    )
    valid = ", ".join(experiments) if experiments else f"none in {runs_root}"
    raise SystemExit(
        f"phbench-status: '{target}' is neither a folder nor an experiment in {runs_root}; "
        f"experiments: {valid}"
    )


def status(argv: list[str] | None = None) -> None:
    """Entry point of `phbench-status` (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="phbench-status",
        description="State, frames, last evaluation and tables of a run folder or experiment.",
    )
    parser.add_argument("target", help="a run folder, an experiment folder or experiment name")
    parser.add_argument(
        "--runs-root", type=Path, default=RUNS_ROOT, help="where experiments live (results/runs)"
    )
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    folder = resolve(args.target, args.runs_root)
    if (folder / EVAL_FILE).is_file():
        print(format_run(read_run(folder)))
        return
    runs = find_runs(folder)
    if not runs:
        raise SystemExit(f"phbench-status: {folder} holds no run (no eval.csv below it)")
    print(format_experiment(folder, [read_run(r) for r in runs]))


if __name__ == "__main__":
    status()
