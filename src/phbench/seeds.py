"""The one syntax of a list of seeds on the command line: ``--seeds`` of every reproduce/ script
and ``reproduce/paired.py --parents``.

    0,1,2      these seeds
    0-4        0 to 4, both included
    0-2,5      ranges and single seeds combined

(The experiment configs' Hydra sweep values, e.g. ``range(0,5)``, are read by
`catalog.sweep_values`; this is the shorter form people type.)
"""

from __future__ import annotations

import argparse
import re

FORMS = "seeds as 0,1,2 or 0-4 (both ends included) or 0-2,5"
_PART = re.compile(r"(\d+)(?:-(\d+))?")


def parse_seeds(text: str) -> tuple[int, ...]:
    """The seeds `text` names, in the order given, each once.

    Raises:
        ValueError: Naming the part that is not a seed or an ascending range, and `FORMS`.
    """
    found: dict[int, None] = {}
    for part in text.split(","):
        match = _PART.fullmatch(part.strip())
        low, high = (int(match[1]), int(match[2] or match[1])) if match else (0, -1)
        if high < low:
            raise ValueError(
                f"'{part.strip()}' of '{text}' is not a seed or a range low-high; {FORMS}"
            )
        found.update(dict.fromkeys(range(low, high + 1)))
    return tuple(found)


def seeds_argument(text: str) -> tuple[int, ...]:
    """`parse_seeds` as an argparse ``type``: bad input gets argparse's error line, exit 2."""
    try:
        return parse_seeds(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
