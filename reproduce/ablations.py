"""Ablations: PH-Dreamer w/o Implicit and w/o Explicit against the full model and R2-Dreamer.

python reproduce/ablations.py --budget smoke            # train the sweep, then write the table
python reproduce/ablations.py --budget paper --no-run   # table from existing records only
"""

from __future__ import annotations

import _sweep

from phbench.results import aggregate


def build(runs: list, args, plan: _sweep.Plan) -> list:
    table = aggregate.ablations(
        runs, plan.budget, reference=_sweep.reference(args), **_sweep.options(plan)
    )
    return _sweep.write_tables(args, plan, [table])


def main(argv: list[str] | None = None) -> list:
    return _sweep.main(
        __doc__.splitlines()[0], "ablations", build, argv, aggregate.ABLATION_METHODS
    )


if __name__ == "__main__":
    main()
