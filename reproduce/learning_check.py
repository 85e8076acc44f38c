"""Learning check: each method's eval-return curve on one task beside policies that learn nothing.

    python reproduce/learning_check.py                      # runs under results/runs/cpu_check
    python reproduce/learning_check.py --runs results/runs/cpu_check --policy-episodes 10

Reads every complete-or-running run folder below --runs for --task, and writes
results/scores/learning_check_<budget>_<task>.csv (one row per method and evaluation, with the
run's status, mean and std of the episode returns, TEC and MSJ; one row per baseline policy)
and prints a markdown summary: final return, the returns of a random and of a zero-action
policy on the same env wrapper (`trivial_policies.py`), TEC/MSJ of the final evaluation, for
methods with an energy probe (PH-Dreamer) the Pearson r of predicted vs MuJoCo energy on the
final evaluation episode, and, where `reproduce/diagnose.py` has measured the run (its
diagnostics.json in the run folder), whether its world model knows what actions do (model /
MuJoCo spread of H-step returns over constant actions, rank correlation).
A cpu-budget number is a cpu-budget number: it says whether a method learns on a small
budget, not what it scores under the paper's protocol.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import trivial_policies

from phbench.metrics.alignment import alignment_metrics
from phbench.rundir import reading, records

REPO = Path(__file__).resolve().parents[1]


def run_identity(run: reading.RunRecord) -> tuple[str, str, int]:
    """(method, task, seed) of a run, from its eval rows or else its summary."""
    if len(run.eval):
        first = run.eval.iloc[0]
        return str(first["method"]), str(first["task"]), int(first["seed"])
    if run.summary:
        return str(run.summary["method"]), str(run.summary["task"]), int(run.summary["seed"])
    raise records.RecordError(run.path, "empty eval.csv and no summary: cannot tell which run")


def run_budget(run: reading.RunRecord) -> str:
    """Budget name of a run: its summary's, else its manifest's; "unknown" without either."""
    for source in (run.summary, run.manifest):
        if source and source.get("budget"):
            return str(source["budget"])
    return "unknown"


def eval_curve(run: reading.RunRecord) -> pd.DataFrame:
    """Per evaluation (env_frames): mean/std of the returns and mean TEC/MSJ over its episodes."""
    grouped = run.eval.groupby("env_frames")
    curve = grouped.agg(
        return_mean=("return", "mean"),
        return_std=("return", "std"),
        episodes=("return", "size"),
        tec_work=("tec_work", "mean"),
        tec_heat=("tec_heat", "mean"),
        msj=("msj", "mean"),
    ).reset_index()
    method, task, seed = run_identity(run)
    status = "complete" if run.complete else "incomplete"
    return curve.assign(method=method, task=task, seed=seed, status=status)


def energy_alignment(run: reading.RunRecord) -> dict[str, float]:
    """r/NRMSE of the final evaluation's energy probe, or {} if the method records none."""
    if run.probes is None:
        return {}
    with np.load(run.probes) as probes:
        if "energy_true" not in probes:
            return {}
        return alignment_metrics(probes)


def action_effect_summary(run: reading.RunRecord) -> dict[str, float | None]:
    """The action-effects summary of the run's diagnostics.json (None where undefined), or {}
    where it has none of this run (`reading.read_diagnostics`)."""
    found = reading.read_diagnostics(run.path)
    return found["action_effects"] if found else {}


def number_text(value: float | None) -> str:
    return "nan" if value is None else f"{value:.2f}"  # diagnostics.json stores NaN as null


def action_effect_cell(effect: dict[str, float | None]) -> str:
    """The summary table's cell: model / MuJoCo spread, rank rho; - where not measured."""
    if not effect:
        return "-"
    spreads = f"{number_text(effect['model_spread'])} / {number_text(effect['real_spread'])}"
    return f"{spreads}, {number_text(effect['rank_rho'])}"


def summary_table(runs: list[reading.RunRecord], policy_returns: dict[str, np.ndarray]) -> str:
    """Markdown: one row per run, then one per baseline policy (name -> episode returns)."""
    lines = [
        "| method | status | env frames | updates | final return (mean +- std) | TEC work | "
        "TEC heat | MSJ | energy r (current / post-action) | action effect: model / MuJoCo "
        "spread, rank rho |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run in runs:
        curve = eval_curve(run)
        last = curve.iloc[-1]
        status = "complete" if run.complete else "incomplete (last eval shown)"
        updates = (run.summary or {}).get("updates", "")
        align = energy_alignment(run)
        r = f"{align['r_current']:.3f} / {align['r_next']:.3f}" if align else "-"
        effect_cell = action_effect_cell(action_effect_summary(run))
        lines.append(
            f"| {curve.method.iloc[0]} | {status} | {int(last.env_frames)} | {updates} | "
            f"{last.return_mean:.1f} +- {last.return_std:.1f} ({int(last.episodes)} eps) | "
            f"{last.tec_work:.4g} | {last.tec_heat:.4g} | {last.msj:.4g} | {r} | {effect_cell} |"
        )
    for name, returns in policy_returns.items():
        lines.append(
            f"| {name} policy | | | | {returns.mean():.1f} +- {returns.std(ddof=1):.1f} "
            f"({len(returns)} eps) | | | | | |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=REPO / "results/runs/cpu_check")
    parser.add_argument("--task", default="walker_stand")
    parser.add_argument("--policy-episodes", type=int, default=10)
    parser.add_argument("--scores", type=Path, default=REPO / "results/scores")
    args = parser.parse_args()

    runs = [reading.read_run(path) for path in reading.find_runs(args.runs)]
    runs = [run for run in runs if run_identity(run)[1] == args.task]
    if not runs:
        raise SystemExit(f"no runs of task {args.task!r} below {args.runs}")
    budgets = {run_budget(run) for run in runs}
    if len(budgets) != 1:
        raise SystemExit(f"runs below {args.runs} mix budgets {sorted(budgets)}; pass one folder")
    budget = budgets.pop()

    policy_returns = {
        policy: trivial_policies.measure_returns(args.task, args.policy_episodes, policy)
        for policy in trivial_policies.POLICIES
    }
    curves = pd.concat([eval_curve(run) for run in runs], ignore_index=True)
    baseline_rows = pd.DataFrame(
        [
            {
                "method": f"{policy}_policy",
                "task": args.task,
                "seed": 0,
                "status": "baseline",
                "env_frames": 0,
                "return_mean": returns.mean(),
                "return_std": returns.std(ddof=1),
                "episodes": len(returns),
            }
            for policy, returns in policy_returns.items()
        ]
    )
    out = args.scores / f"learning_check_{budget}_{args.task}.csv"
    columns = ["method", "task", "seed", "status", "env_frames", "return_mean", "return_std"]
    columns += ["episodes", "tec_work", "tec_heat", "msj"]
    table = pd.concat([curves, baseline_rows], ignore_index=True)[columns]
    records.atomic_write_text(out, table.to_csv(index=False))
    print(f"{budget}-budget learning check on {args.task} ({out}):\n")
    print(summary_table(runs, policy_returns))


if __name__ == "__main__":
    main()
