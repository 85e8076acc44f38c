"""Ablations: PH-Dreamer w/o Implicit and w/o Explicit against the full model and R2-Dreamer."""

from __future__ import annotations

import _sweep

from phbench.results import aggregate


def main(argv: list[str] | None = None) -> list:
    args = _sweep.parser(__doc__.splitlines()[0], "ablations").parse_args(argv)
    _sweep.run_sweep(args)
    runs = _sweep.load(args)
    built = [
        aggregate.ablations(
            runs,
            args.budget,
            reference=_sweep.reference(args),
            **_sweep.options(args, aggregate.ABLATION_METHODS),
        )
    ]
    return _sweep.write_tables(args, built)


if __name__ == "__main__":
    main()
