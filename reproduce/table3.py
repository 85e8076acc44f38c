"""Table 3: TEC and MSJ normalised by R2-Dreamer, and their change relative to it.

python reproduce/table3.py --budget smoke            # train the sweep, then write the table
python reproduce/table3.py --budget paper --no-run   # table from records and scores only

R2-Dreamer's runs are the normaliser: they are loaded even when --methods leaves them out.
"""

from __future__ import annotations

import _sweep


def build(chosen, args, plan: _sweep.Plan) -> list:
    return _sweep.write_tables(args, plan, _sweep.tables_of(args, plan, chosen, ["table3_energy"]))


def main(argv: list[str] | None = None) -> list:
    return _sweep.main(__doc__.splitlines()[0], "table3", build, argv)


if __name__ == "__main__":
    main()
