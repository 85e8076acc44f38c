"""Table 3: cross-task normalised TEC and MSJ, and their change relative to R2-Dreamer.

python reproduce/table3.py --budget smoke            # train the sweep, then write the table
python reproduce/table3.py --budget paper --no-run   # table from existing records only
"""

from __future__ import annotations

import _sweep

from phbench.results import aggregate


def build(runs: list, args, plan: _sweep.Plan) -> list:
    table = aggregate.table3_energy(
        runs, plan.budget, reference=_sweep.reference(args), **_sweep.options(plan)
    )
    return _sweep.write_tables(args, plan, [table])


def main(argv: list[str] | None = None) -> list:
    return _sweep.main(__doc__.splitlines()[0], "table3", build, argv, aggregate.TABLE3_METHODS)


if __name__ == "__main__":
    main()
