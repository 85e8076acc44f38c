"""Ablations: PH-Dreamer's variants (every method config built on ph_dreamer) against the full
model and R2-Dreamer: TEC and MSJ as in Table 3, and the mean final return.

python reproduce/ablations.py --budget smoke            # train the sweep, then write the table
python reproduce/ablations.py --budget paper --no-run   # table from records and scores only
"""

from __future__ import annotations

import _sweep


def build(chosen, args, plan: _sweep.Plan) -> list:
    return _sweep.write_tables(args, plan, _sweep.tables_of(args, plan, chosen, ["ablations"]))


def main(argv: list[str] | None = None) -> list:
    return _sweep.main(__doc__.splitlines()[0], "ablations", build, argv)


if __name__ == "__main__":
    main()
