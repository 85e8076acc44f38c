"""Figures: learning curves, the 3-D PCA phase space (Figure 2), energy alignment (Figure 3)."""

from __future__ import annotations

from pathlib import Path

import _sweep

from phbench.results import aggregate, figures


def main(argv: list[str] | None = None) -> list:
    args = _sweep.parser(__doc__.splitlines()[0], "table1").parse_args(argv)
    _sweep.run_sweep(args)
    runs = _sweep.load(args)
    tasks = args.tasks or aggregate.PAPER_TASKS
    out = args.out or Path("results/figures")
    paths = figures.figures_from_runs(runs, out, tasks, budget=args.budget)
    for path in paths:
        print(f"wrote {path}")
    return paths


if __name__ == "__main__":
    main()
