"""Table 1: final evaluation return (best of seeds, mean ± std, IQM [95% CI]) and imagined rewards.

python reproduce/table1.py --budget smoke            # train the sweep, then write the tables
python reproduce/table1.py --budget paper --no-run   # tables from records and scores only
python reproduce/table1.py --budget paper --launcher slurm hydra.launcher.partition=gpu
python reproduce/table1.py --experiment cpu_study --no-run   # the cpu study's Table 1
"""

from __future__ import annotations

import _sweep


def build(chosen, args, plan: _sweep.Plan) -> list:
    built = _sweep.tables_of(args, plan, chosen, ["table1_returns", "table1_imagined"])
    return _sweep.write_tables(args, plan, built)


def main(argv: list[str] | None = None) -> list:
    return _sweep.main(__doc__.splitlines()[0], "table1", build, argv)


if __name__ == "__main__":
    main()
