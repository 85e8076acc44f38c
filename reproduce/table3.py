"""Table 3: cross-task normalised TEC and MSJ, and their change relative to R2-Dreamer."""

from __future__ import annotations

import _sweep

from phbench.results import aggregate


def main(argv: list[str] | None = None) -> list:
    args = _sweep.parser(__doc__.splitlines()[0], "table3").parse_args(argv)
    _sweep.run_sweep(args)
    runs = _sweep.load(args)
    built = [
        aggregate.table3_energy(
            runs,
            args.budget,
            reference=_sweep.reference(args),
            **_sweep.options(args, aggregate.TABLE3_METHODS),
        )
    ]
    return _sweep.write_tables(args, built)


if __name__ == "__main__":
    main()
