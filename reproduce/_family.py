"""The paired experiment's families (`reproduce/paired.py`): a parent and what hangs on it, bound
to the parent's kept pair, and the compact records each run exports."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

from phbench.fork import pair_digest
from phbench.loop import KEPT_CHECKPOINT, kept_pair_dir
from phbench.report import paired
from phbench.rundir import export, reading, records, scores

if TYPE_CHECKING:
    from paired import Layout  # where the experiment's runs and records live


def export_records(run_dir: Path, folder: Path) -> None:
    """A run's compact records: its run records (`export.write_run_records`: manifest, summary
    if complete, train trace) and its evaluations."""
    export.write_run_records(run_dir, folder)
    rows = reading.read_eval(run_dir / records.EVAL_FILE)
    records.atomic_write_text(folder / scores.EVAL_FILE, scores.eval_text(rows))


@cache
def cached_pair_digest(checkpoint: Path, mtime_ns: int, size: int) -> str:
    """`pair_digest`, once per file version (a kept checkpoint is tens of MB)."""
    return pair_digest(checkpoint)


@dataclass(frozen=True)
class Family:
    """Parent `seed`'s family: its kept pair on this machine and its committed records (the
    parent's evaluation and action-gradient check, each fork's records and evaluation)."""

    layout: Layout
    seed: int

    @property
    def pair_path(self) -> Path:
        return kept_pair_dir(self.layout.parent(self.seed), self.layout.frames) / KEPT_CHECKPOINT

    def here(self) -> bool:
        """Whether this machine holds the parent's kept pair."""
        return self.pair_path.exists()

    def pair(self) -> str:
        stat = self.pair_path.stat()
        return cached_pair_digest(self.pair_path, stat.st_mtime_ns, stat.st_size)

    def forks(self) -> list[tuple[str, int]]:
        return [
            (arm, k) for arm, spec in self.layout.plan["arms"].items() for k in spec["fork_seeds"]
        ]

    def fork_scores(self, arm: str, fork_seed: int) -> Path:
        return self.layout.scores / "forks" / f"seed{self.seed}" / arm / f"fork_seed{fork_seed}"

    def evaluations(self) -> list[Path]:
        return [self.layout.evaluation(self.seed, paired.PARENT_ARM)] + [
            self.layout.evaluation(self.seed, arm, k) for arm, k in self.forks()
        ]

    def committed_pairs(self) -> set[str]:
        """The pair digests the committed records name: evaluations' `pair` column, forks'
        manifests."""
        found: set[str] = set()
        for path in self.evaluations():
            if path.exists():
                found.update(paired.read_pairs(path))
        for arm, k in self.forks():
            manifest = self.fork_scores(arm, k) / records.MANIFEST_FILE
            if manifest.exists():
                fork = (records.read_json_object(manifest).get("config") or {}).get("fork") or {}
                found.add(str(fork.get("pair_sha256", "unknown")))
        return found

    def complete(self) -> bool:
        """Every committed record of the family exists, all descending from one pair."""
        outputs = [*self.evaluations(), self.layout.gradient(self.seed)]
        return (
            all(path.exists() for path in outputs)
            and all(records.is_complete(self.fork_scores(arm, k)) for arm, k in self.forks())
            and len(self.committed_pairs()) == 1
        )

    def foreign(self) -> bool:
        """The parent here is not the one the committed records descend from."""
        if not self.here():
            return False
        committed = self.committed_pairs()
        return bool(committed) and self.pair() not in committed

    def stale(self) -> bool:
        """Committed records of an incomplete family that the parent here supersedes."""
        return self.foreign() and not self.complete()

    def done(self, output_ok) -> bool:
        """Whether a job below the parent is done: the family is complete, or the parent is here,
        the committed records are its own, and the job's output exists."""
        return self.complete() or (self.here() and not self.stale() and output_ok())

    def output_done(self, path: Path):
        """`done` of a job whose output is the file `path`."""
        return lambda: self.done(path.exists)

    def retire(self) -> list[Path]:
        """Remove the family's committed records (git's history keeps them)."""
        scores = self.layout.scores
        removed = [
            path
            for path in (
                scores / "paired_eval" / f"seed{self.seed}",
                scores / "forks" / f"seed{self.seed}",
                scores / "parents" / f"seed{self.seed}",
                self.layout.gradient(self.seed),
            )
            if path.exists()
        ]
        for path in removed:
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        return removed

    def note(self) -> str | None:
        """A line on a parent here that the committed records do not descend from, or None."""
        if not self.foreign():
            return None
        committed = ", ".join(sorted(self.committed_pairs()))
        if self.complete():
            return (
                f"parent {self.seed}: its committed family is complete (pair {committed}); "
                f"the parent here (pair {self.pair()}) is not used"
            )
        return (
            f"parent {self.seed}: the parent here (pair {self.pair()}) supersedes the committed "
            f"records of pair {committed}: they are retired and the family is redone"
        )

    def export_parent(self) -> None:
        """The parent's records, once it is done; first the records it supersedes are retired.
        A complete committed family keeps its records."""
        if self.foreign():
            print(f"paired.py: {self.note()}", flush=True)
            if self.complete():
                return
            for path in self.retire():
                print(f"paired.py: retired {path}", flush=True)
        export_records(
            self.layout.parent(self.seed), self.layout.scores / "parents" / f"seed{self.seed}"
        )
