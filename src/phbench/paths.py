"""Where phbench's files live: the configs beside the package, and the results folders every
command defaults to (relative to the working directory, the repository root in the Makefile)."""

from __future__ import annotations

from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
RUNS_ROOT = Path("results/runs")  # <experiment>/<method>/<task>/seed<k>/: run folders
SCORES_ROOT = Path("results/scores")  # compact, committed records of complete runs
TABLES_ROOT = Path("results/tables")
FIGURES_ROOT = Path("results/figures")


def config_choices(group: str) -> list[str]:
    """The configs of one Hydra group (`method`, `budget`, ...), by name."""
    return sorted(p.stem for p in (CONFIG_DIR / group).glob("*.yaml"))
