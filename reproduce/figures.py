"""Figures: learning curves, the 3-D PCA phase space (Figure 2), energy alignment (Figure 3).

python reproduce/figures.py --budget smoke --no-run   # figures of the Table 1 runs
"""

from __future__ import annotations

from pathlib import Path

import _sweep

from phbench.results import aggregate, figures


def build(runs: list, args, plan: _sweep.Plan) -> list:
    out = args.out or Path("results/figures")
    paths = figures.figures_from_runs(runs, out, plan.tasks, budget=plan.budget)
    for path in paths:
        print(f"wrote {path}")
    return paths


def main(argv: list[str] | None = None) -> list:
    return _sweep.main(__doc__.splitlines()[0], "table1", build, argv, aggregate.TABLE1_METHODS)


if __name__ == "__main__":
    main()
