"""Figures: learning curves, the 3-D PCA phase space (Figure 2), energy alignment (Figure 3).

python reproduce/figures.py --no-run                          # figures of the Table 1 runs
python reproduce/figures.py --experiment cpu_study --no-run   # the cpu study's figures
"""

from __future__ import annotations

import _sweep

from phbench import paths
from phbench.report import artefacts


def build(chosen, args, plan: _sweep.Plan) -> list:
    out = args.out or artefacts.out_dir(paths.FIGURES_ROOT, plan.experiment_name, chosen.budget)
    methods = plan.methods if args.methods else None
    written = artefacts.write_figures(chosen, out, plan.tasks, methods)
    for path in written:
        print(f"wrote {path}")
    return written


def main(argv: list[str] | None = None) -> list:
    return _sweep.main(__doc__.splitlines()[0], "table1", build, argv)


if __name__ == "__main__":
    main()
