"""Which compact scores a table or figure is built from, and what protocol they ran.

`load` reads ``<scores root>/<experiment>/<budget>/<method>/<task>/seed<k>/`` (written by
`phbench.rundir.scores`) and applies the selection the command asked for:

- the budget: the one given, or with none given the one the scores hold (refused, naming them,
  when there are several);
- ``tasks`` and ``seeds`` filter what is loaded, so best-of-N is over the N seeds asked for;
  methods are not filtered here, only chosen as rows by the builders, so a normaliser
  (R2-Dreamer in Table 3) is there even when the rows leave it out;
- two scores of one (method, task, seed) are refused, naming both folders, and so are runs of
  one (method, task) cell whose configs differ in anything but the seed, naming the keys.

A `Protocol` says what was run (frames, model, train ratio, seeds per cell) and whether that is
the paper's protocol, for the captions.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from phbench.rundir import manifest, reading, records, scores

PAPER_PROTOCOL = {"budget_env_frames": 500_000, "model": "size12m", "train_ratio": 512}
PAPER_SEEDS = 5  # seeds per cell of the paper experiments (docs/protocol.md §3)
PAPER_MODEL_LABEL = "size12M"


class SelectionError(ValueError):
    """Nothing (or something inconsistent) to build from; the message is one line."""


@dataclass
class ScoreRecord:
    """One run's compact score as loaded: its folder, score.json and evaluation rows."""

    folder: Path
    score: dict[str, Any]
    eval: pd.DataFrame

    @property
    def method(self) -> str:
        return str(self.score["method"])

    @property
    def task(self) -> str:
        return str(self.score["task"])

    @property
    def seed(self) -> int:
        return int(self.score["seed"])

    @property
    def name(self) -> str:
        return f"{self.method}/{self.task}/seed{self.seed}"

    @functools.cached_property
    def diagnostics(self) -> dict[str, Any] | None:
        """diagnostics.json beside the score (`phbench.diagnostics`), None if never measured."""
        return reading.read_diagnostics(self.folder)

    @functools.cached_property
    def arrays(self) -> dict[str, np.ndarray]:
        """probes.npz of the score (Figures 2 and 3), read on first use."""
        return scores.arrays_of(self.folder)


@dataclass(frozen=True)
class Protocol:
    """What the runs of a table or figure ran, for its caption."""

    budget: str
    env_frames: tuple[int, ...]
    models: tuple[str, ...]
    train_ratios: tuple[int, ...]
    seeds: tuple[int, int]  # fewest, most per (method, task) cell with data
    reproduction: bool

    def text(self) -> str:
        """ "20,000 env frames, model 'cpu', train ratio 128, 3 seeds per cell (budget 'cpu')"."""
        if not self.env_frames:
            return f"no runs (budget '{self.budget}')"
        parts = [" / ".join(f"{f:,}" for f in self.env_frames) + " env frames"]
        if self.models:
            parts.append("model " + " / ".join(f"'{m}'" for m in self.models))
        if self.train_ratios:
            parts.append("train ratio " + " / ".join(str(r) for r in self.train_ratios))
        low, high = self.seeds
        parts.append(f"{low if low == high else f'{low}-{high}'} seed(s) per cell")
        return ", ".join(parts) + f" (budget '{self.budget}')"

    def verdict(self) -> str:
        """The sentence saying whether the numbers compare with the paper's."""
        paper = (
            f"{PAPER_PROTOCOL['budget_env_frames']:,} env frames, {PAPER_MODEL_LABEL}, "
            f"train ratio {PAPER_PROTOCOL['train_ratio']}, {PAPER_SEEDS} seeds"
        )
        if self.reproduction:
            return f"Reproduction under the paper's protocol ({paper})."
        return (
            f"NOT the paper's protocol ({paper}): not a reproduction, and not comparable "
            "with the paper's numbers."
        )


@dataclass
class Selection:
    """The compact scores one table or figure is built from (one experiment, one budget)."""

    experiment: str
    budget: str
    records: list[ScoreRecord]
    root: Path
    seeds: tuple[int, ...] | None = None  # the seeds asked for (None: every seed found)

    def runs(self, method: str, task: str) -> list[ScoreRecord]:
        """Runs of one (method, task), by seed."""
        return sorted(
            (r for r in self.records if (r.method, r.task) == (method, task)),
            key=lambda r: r.seed,
        )

    def of(self, methods: Iterable[str]) -> list[ScoreRecord]:
        wanted = set(methods)
        return [r for r in self.records if r.method in wanted]

    def eval_rows(self, methods: Iterable[str] | None = None) -> pd.DataFrame:
        chosen = self.records if methods is None else self.of(methods)
        if not chosen:
            return pd.DataFrame(columns=list(records.EVAL_COLUMNS))
        return pd.concat([r.eval for r in chosen], ignore_index=True)

    def protocol(self, methods: Iterable[str] | None = None) -> Protocol:
        """The protocol of the runs of `methods` (default all)."""
        chosen = self.records if methods is None else self.of(methods)
        per_cell: dict[tuple[str, str], int] = {}
        for r in chosen:
            per_cell[(r.method, r.task)] = per_cell.get((r.method, r.task), 0) + 1
        protocols = [r.score["protocol"] for r in chosen]
        frames = tuple(sorted({int(p["budget_env_frames"]) for p in protocols}))
        models = tuple(sorted({str(p["model"]) for p in protocols if p["model"]}))
        ratios = tuple(sorted({int(p["train_ratio"]) for p in protocols if p["train_ratio"]}))
        counts = list(per_cell.values())
        seeds = (min(counts), max(counts)) if counts else (0, 0)
        matches = bool(protocols) and all(
            all(p.get(k) == v for k, v in PAPER_PROTOCOL.items()) for p in protocols
        )
        return Protocol(
            budget=self.budget,
            env_frames=frames,
            models=models,
            train_ratios=ratios,
            seeds=seeds,
            reproduction=matches and seeds[0] >= PAPER_SEEDS,
        )


def budgets(scores_root: Path | str, experiment: str) -> list[str]:
    """Budgets with at least one score under ``<scores root>/<experiment>/``."""
    base = Path(scores_root) / experiment
    if not base.is_dir():
        return []
    return sorted(p.name for p in base.iterdir() if p.is_dir() and any(p.rglob(scores.SCORE_FILE)))


SEED_KEYS = ("seed", "run_name")  # differ between the seeds of a cell (run_name holds the seed)


def _differing_keys(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    """Config keys that differ between two runs of a cell (the seed is expected to differ)."""
    # config_changes fills a key the older config lacks from ADDED_KEY_DEFAULTS only in one
    # direction; a key differs when it does in both.
    forward = manifest.config_changes(a, b)
    backward = {change.split(":")[0] for change in manifest.config_changes(b, a)}
    return [c for c in forward if c.split(":")[0] in backward and c.split(":")[0] not in SEED_KEYS]


def check_cells(chosen: Sequence[ScoreRecord]) -> None:
    """Refuse duplicates and runs of one cell with different configs (one line each)."""
    seen: dict[tuple[str, str, int], ScoreRecord] = {}
    first: dict[tuple[str, str], ScoreRecord] = {}
    for record in chosen:
        key = (record.method, record.task, record.seed)
        if key in seen:
            raise SelectionError(
                f"two records of {record.name}: {seen[key].folder} and {record.folder}"
            )
        seen[key] = record
        cell = (record.method, record.task)
        if cell not in first:
            first[cell] = record
            continue
        changes = _differing_keys(first[cell].score["config"], record.score["config"])
        if changes:
            shown = "; ".join(changes[:6]) + ("; ..." if len(changes) > 6 else "")
            raise SelectionError(
                f"runs of {record.method}/{record.task} differ in config: seed"
                f"{first[cell].seed} ({first[cell].folder}) vs seed{record.seed} "
                f"({record.folder}): {shown}"
            )


def load(
    scores_root: Path | str,
    experiment: str,
    budget: str | None = None,
    tasks: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
) -> Selection:
    """The compact scores of one experiment and budget, filtered by tasks and seeds.

    Raises:
        SelectionError: No score for the experiment (or the budget, or after filtering); several
            budgets and none chosen; a duplicate run; a cell with differing configs.
    """
    root = Path(scores_root)
    base = root / experiment
    found = budgets(root, experiment)
    if not found:
        raise SelectionError(
            f"no compact scores of experiment '{experiment}' in {base} (looked for "
            f"<budget>/<method>/<task>/seed<k>/{scores.SCORE_FILE}) and no complete run to "
            "make them from: nothing written"
        )
    if budget is None:
        if len(found) > 1:
            raise SelectionError(
                f"scores of several budgets in {base}: {', '.join(found)}; pick one with "
                "BUDGET=<name> (--budget)"
            )
        budget = found[0]
    elif budget not in found:
        raise SelectionError(
            f"no scores of budget '{budget}' for experiment '{experiment}' in {base} "
            f"(it holds: {', '.join(found)}); nothing written"
        )
    chosen = []
    for path in sorted((base / budget).rglob(scores.SCORE_FILE)):
        compact = scores.read(path.parent)
        record = ScoreRecord(folder=path.parent, score=compact.score, eval=compact.eval)
        if str(record.score["budget"]) != budget:
            raise SelectionError(f"{path}: budget {record.score['budget']}, filed under {budget}")
        if tasks is not None and record.task not in tasks:
            continue
        if seeds is not None and record.seed not in seeds:
            continue
        chosen.append(record)
    if not chosen:
        wanted = [f"tasks {list(tasks)}" if tasks else "", f"seeds {list(seeds)}" if seeds else ""]
        raise SelectionError(
            f"no scores of experiment '{experiment}' at budget '{budget}' in {base / budget} "
            f"for {' and '.join(w for w in wanted if w)}: nothing written"
        )
    check_cells(chosen)
    return Selection(
        experiment=experiment,
        budget=budget,
        records=chosen,
        root=root,
        seeds=tuple(sorted(int(s) for s in seeds)) if seeds is not None else None,
    )
