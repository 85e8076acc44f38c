"""Table 2: log phase volume of R2-Dreamer and PH-Dreamer per task group, and its reduction.

Reads the probes of the Table 1 runs (r2dreamer and ph_dreamer) unless --experiment says otherwise.
"""

from __future__ import annotations

import _sweep

from phbench.results import aggregate


def main(argv: list[str] | None = None) -> list:
    args = _sweep.parser(__doc__.splitlines()[0], "table1").parse_args(argv)
    _sweep.run_sweep(args)
    runs = _sweep.load(args)
    built = [
        aggregate.table2_phase_volume(
            runs, args.budget, reference=_sweep.reference(args), **_sweep.options(args, None)
        )
    ]
    return _sweep.write_tables(args, built)


if __name__ == "__main__":
    main()
