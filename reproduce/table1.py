"""Table 1: final evaluation return (best of seeds, mean ± std, IQM [95% CI]) and imagined rewards.

python reproduce/table1.py --budget smoke            # train the sweep, then write the tables
python reproduce/table1.py --budget paper --no-run   # tables from existing records only
"""

from __future__ import annotations

import _sweep

from phbench.results import aggregate


def main(argv: list[str] | None = None) -> list:
    args = _sweep.parser(__doc__.splitlines()[0], "table1").parse_args(argv)
    _sweep.run_sweep(args)
    runs = _sweep.load(args)
    kwargs = dict(
        budget=args.budget,
        reference=_sweep.reference(args),
        **_sweep.options(args, aggregate.TABLE1_METHODS),
    )
    built = [aggregate.table1_returns(runs, **kwargs), aggregate.table1_imagined(runs, **kwargs)]
    return _sweep.write_tables(args, built)


if __name__ == "__main__":
    main()
