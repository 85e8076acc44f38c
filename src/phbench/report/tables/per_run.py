"""Tables of single runs, one sub-row per (task, seed): every run's returns and energies, and
every run's diagnostics beside its final return."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from phbench.report import catalog
from phbench.report.selection import Selection
from phbench.report.tabledata import cell
from phbench.report.tables.cells import MSJ_LABEL, MSJ_UNIT, number_cell
from phbench.report.tables.returns import baselines_sentences
from phbench.report.tables.spec import Column, Computed, Context, Stat, TableSpec
from phbench.rundir import scores

RUN_COLUMNS = (
    Column("previous", "Previous return", 1),
    Column("final", "Final return", 1),
    Column("tec_work", "TEC work", 1),
    Column("tec_heat", "TEC heat", 1),
    Column("msj", MSJ_LABEL, 1),
    Column("r_current", "r (current)", 2),
    Column("r_next", "r (post-action)", 2),
)
DIAGNOSTIC_COLUMNS = (
    Column("final", "Final return", 1),
    Column("policy_mean", "Policy mean, fixed starts", 1),
    Column("policy_samples", "Policy samples, fixed starts", 1),
    Column("spread_ratio", "Action effect: model / MuJoCo spread", 2),
    Column("rank_rho", "Action effect: rank rho", 2),
    Column("kl_below_free", "Raw KL < free bits (% of updates)", 0),
)


def run_stat(task: str, seed: int) -> str:
    """The sub-row id of one run."""
    return f"{task}/seed{seed}"


def run_stats(context: Context) -> tuple[Stat, ...]:
    """A sub-row per (task, seed) of the grid, trained or not."""
    return tuple(
        Stat(run_stat(t, s), f"{catalog.task_label(t)} seed {s}")
        for t in context.tasks
        for s in context.seeds
    )


def evaluation_frames(record) -> list[int]:
    """The env frames of a run's evaluations, in order."""
    return sorted(int(f) for f in record.eval["env_frames"].unique())


def grid_runs(selection: Selection, methods, tasks, seeds):
    """(method, task, seed, sub-row id, its complete record or None) of every run of the grid,
    in the per-run tables' order."""
    for method in methods:
        done = {(r.task, r.seed): r for r in selection.of([method]) if r.task in tasks}
        for task in tasks:
            for seed in seeds:
                yield method, task, seed, run_stat(task, seed), done.get((task, seed))


def run_cells(record, stat: str) -> list[dict[str, Any]]:
    """One run's cells in `runs`: its last two evaluations (mean ± sample std over episodes),
    the final evaluation's TEC work, heat and MSJ (means over episodes), and its energy r where
    it has an energy model."""
    frame, frames, row = record.eval, evaluation_frames(record), record.method

    def returns_at(column: str, frames_at: int | None) -> dict[str, Any]:
        if frames_at is None:
            return number_cell(row, stat, column, None)
        values = frame.loc[frame["env_frames"] == frames_at, "return"].to_numpy(float)
        spread = float(values.std(ddof=1)) if values.size > 1 else np.nan
        return number_cell(row, stat, column, values.mean(), std=spread, n=int(values.size))

    last = frame[frame["env_frames"] == frames[-1]]
    out = [
        returns_at("previous", frames[-2] if len(frames) > 1 else None),
        returns_at("final", frames[-1]),
        number_cell(row, stat, "tec_work", last["tec_work"].mean()),
        number_cell(row, stat, "tec_heat", last["tec_heat"].mean()),
        number_cell(row, stat, "msj", last["msj"].mean() / MSJ_UNIT),
    ]
    fit = record.score.get("alignment")  # None: no energy model
    for column in ("r_current", "r_next"):
        if fit is None:
            out.append(number_cell(row, stat, column, None))
        else:  # an r stored as null was NaN (a constant series)
            value = fit.get(column)
            out.append(number_cell(row, stat, column, np.nan if value is None else value))
    return out


def untrained_text(missing: dict[str, dict[str, list[int]]]) -> str:
    """ "DreamerV3: Walker-S seeds 1, 2" from method -> task -> seeds ("" when none)."""

    def seeds_text(task: str, seeds: Sequence[int]) -> str:
        word = "seed" if len(seeds) == 1 else "seeds"
        return f"{catalog.task_label(task)} {word} {', '.join(map(str, seeds))}"

    return "; ".join(
        f"{catalog.display_name(method)}: "
        + "; ".join(seeds_text(task, seeds) for task, seeds in per_task.items())
        for method, per_task in missing.items()
    )


def runs_cells(context: Context) -> Computed:
    """Every run of the grid on its own: the numbers the other tables aggregate over seeds, so a
    reader sees which seed moves a mean; the caption gives the baseline policies' returns on the
    same tasks and names the runs without a complete record."""
    cells: list[dict[str, Any]] = []
    missing: dict[str, dict[str, list[int]]] = {}  # method -> task -> seeds without a run
    previous: set[int] = set()  # frames of the evaluations before the last
    for method, task, seed, stat, record in grid_runs(
        context.selection, context.rows, context.tasks, context.seeds
    ):
        if record is not None:
            cells += run_cells(record, stat)
            previous.update(evaluation_frames(record)[-2:-1])
        else:
            cells += [cell(method, stat, column.id) for column in RUN_COLUMNS]
            missing.setdefault(method, {}).setdefault(task, []).append(seed)
    facts = {
        "previous": " / ".join(f"{f:,}" for f in sorted(previous)) or "none",
        "baselines_on": baselines_sentences(context),
        "untrained": untrained_text(missing),
    }
    return Computed(cells, stats=run_stats(context), facts=facts)


# Single runs: no sub-row is the bold one, so nothing is bold and the footnote names no cell (the
# caption names the untrained runs by seed instead).
RUNS = TableSpec(name="runs", compute=runs_cells, columns=RUN_COLUMNS, bold_stat="")


def collapse_cell(record, stat: str) -> dict[str, Any]:
    """The share of a run's logged updates whose raw KL is below the free bits
    (`metrics.collapse`), from its committed train.csv.gz; ``n/l`` where it lacks the column."""
    from phbench.metrics import collapse

    path = Path(record.folder) / scores.TRAIN_TRACE_FILE
    train = pd.read_csv(path, usecols=lambda c: c == collapse.RAW_KL) if path.exists() else None
    kl_free = float((record.score.get("config") or {}).get("kl_free", 1.0))
    fraction = None if train is None else collapse.below_free_bits(train, kl_free)
    if fraction is None:
        return cell(record.method, stat, "kl_below_free", status="n/l")
    return number_cell(record.method, stat, "kl_below_free", 100 * fraction)


def diagnostic_cells(record, stat: str) -> list[dict[str, Any]]:
    """One run's cells in `diagnostics`: its final evaluation (as in `runs`) beside what
    `phbench.diagnostics` measured from its final checkpoint; ``n/m`` where nothing was."""
    row, found = record.method, record.diagnostics
    out = [next(c for c in run_cells(record, stat) if c["column"] == "final")]
    out.append(collapse_cell(record, stat))
    if found is None:
        return out + [
            cell(row, stat, column.id, status="n/m") for column in DIAGNOSTIC_COLUMNS[1:-1]
        ]
    for column, key in (
        ("policy_mean", "policy_mean_returns"),
        ("policy_samples", "policy_sample_returns"),
    ):
        values = np.asarray(found[key], dtype=float)
        out.append(
            number_cell(row, stat, column, values.mean(), std=values.std(ddof=1), n=values.size)
        )
    effects = found["action_effects"]
    for column in ("spread_ratio", "rank_rho"):
        value = effects.get(column)  # stored as null where undefined (a constant series)
        out.append(number_cell(row, stat, column, np.nan if value is None else value))
    return out


def diagnostics_cells(context: Context) -> Computed:
    """Every run's final return beside its diagnostics (`phbench.diagnostics`): its final policy
    over more episodes, from starts shared by every run, acting with its mean and with its
    samples, and whether its world model knows what actions do; the caption counts the runs
    measured."""
    cells: list[dict[str, Any]] = []
    scored = measured = 0
    episodes: set[int] = set()
    setups: set[tuple[int, int]] = set()  # (start states, horizon) of the action probe
    finals: set[int] = set()  # episodes of the runs' final evaluations
    for method, _, _, stat, record in grid_runs(
        context.selection, context.rows, context.tasks, context.seeds
    ):
        if record is None:
            cells += [cell(method, stat, column.id) for column in DIAGNOSTIC_COLUMNS]
            continue
        cells += (found_cells := diagnostic_cells(record, stat))
        finals.add(found_cells[0]["n"])
        scored += 1
        if (found := record.diagnostics) is not None:
            measured += 1
            episodes.add(int(found["episodes"]))
            setup = found["action_effects_setup"]
            setups.add((len(setup["starts"]), int(setup["horizon"])))
    facts = {
        "measured": measured,
        "scored": scored,
        "finals": " / ".join(str(e) for e in sorted(finals)) or "its",
        "episodes": " / ".join(str(e) for e in sorted(episodes)) or "n",
        "starts": " / ".join(str(n) for n, _ in sorted(setups)) or "a few",
        "horizons": " / ".join(f"{h}-step" for _, h in sorted(setups)) or "H-step",
    }
    return Computed(cells, stats=run_stats(context), facts=facts)


DIAGNOSTICS = TableSpec(
    name="diagnostics", compute=diagnostics_cells, columns=DIAGNOSTIC_COLUMNS, bold_stat=""
)
