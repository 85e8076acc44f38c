"""Table 1: final evaluation return (best of seeds, mean ± std, IQM [95% CI]) and imagined rewards.

python reproduce/table1.py --budget smoke            # train the sweep, then write the tables
python reproduce/table1.py --budget paper --no-run   # tables from existing records only
python reproduce/table1.py --budget paper --launcher slurm hydra.launcher.partition=gpu
"""

from __future__ import annotations

import _sweep

from phbench.results import aggregate


def build(runs: list, args, plan: _sweep.Plan) -> list:
    kwargs = dict(budget=plan.budget, reference=_sweep.reference(args), **_sweep.options(plan))
    built = [aggregate.table1_returns(runs, **kwargs), aggregate.table1_imagined(runs, **kwargs)]
    return _sweep.write_tables(args, plan, built)


def main(argv: list[str] | None = None) -> list:
    return _sweep.main(__doc__.splitlines()[0], "table1", build, argv, aggregate.TABLE1_METHODS)


if __name__ == "__main__":
    main()
