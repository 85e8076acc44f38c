"""Copies of committed tables in Markdown documents, kept equal to the files the report writes.

A block in a document::

    <!-- table: results/tables/cpu_study/cpu/table1_returns.md -->
    |  |  | Walker-S |
    |---|---|---|
    ...
    <!-- /table -->

holds the pipe-table lines of the named file (its caption and legend stay in the file, which the
surrounding prose cites), the path relative to the repository root. `refresh` rewrites every
block from its file and `stale` names the blocks that differ from theirs:
`python reproduce/readme_tables.py` refreshes README.md (`make tables-from-records` and
`make study` run it after rebuilding the tables), and a test fails while a block is stale, so
the README never shows numbers the committed scores no longer give.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

OPEN = re.compile(r"^<!-- table: (\S+) -->$")
OPENING = "<!-- table:"  # a line starting so must be a whole OPEN marker
CLOSE = "<!-- /table -->"


class ReadmeError(ValueError):
    """A block that cannot be read or filled (unclosed, nested, or naming no table file)."""


@dataclass(frozen=True)
class Block:
    """One block: the table file it copies and its content lines' span `[start, end)` in the
    document's lines (`end` is the closing marker's line)."""

    source: str
    start: int
    end: int


def blocks(lines: list[str]) -> list[Block]:
    """The document's blocks, in order.

    Raises:
        ReadmeError: A block opened inside another, or never closed, a closing marker without
            an opening one, or a malformed opening marker; the message names the line.
    """
    found: list[Block] = []
    source, start = None, 0
    for number, line in enumerate(lines):
        opened = OPEN.match(line.strip())
        if line.strip().startswith(OPENING) and not opened:
            raise ReadmeError(
                f"line {number + 1}: {line.strip()!r} is no marker; write {OPENING} PATH -->"
            )
        if opened:
            if source is not None:
                raise ReadmeError(f"line {number + 1}: a table block opens inside another")
            source, start = opened.group(1), number + 1
        elif line.strip() == CLOSE:
            if source is None:
                raise ReadmeError(f"line {number + 1}: {CLOSE} without an opening marker")
            found.append(Block(source, start, number))
            source = None
    if source is not None:
        raise ReadmeError(f"line {start}: the block of {source} is never closed with {CLOSE}")
    return found


def table_lines(root: Path | str, source: str) -> list[str]:
    """The pipe-table lines of a Markdown table file (`tables.to_markdown`'s rows); `source` is
    relative to `root` and stays inside it."""
    if Path(source).is_absolute() or ".." in Path(source).parts:
        raise ReadmeError(f"table block names {source}: give a path inside {root}")
    path = Path(root) / source
    if not path.is_file():
        raise ReadmeError(f"table block names {source}, which does not exist under {root}")
    text = path.read_text(encoding="utf-8")
    rows = [line for line in text.splitlines() if line.startswith("|")]
    if not rows:
        raise ReadmeError(f"table block names {source}, which holds no Markdown table")
    return rows


def refresh(text: str, root: Path | str) -> str:
    """`text` with every block's content replaced by its table file's rows."""
    lines = text.splitlines()
    for block in reversed(blocks(lines)):  # from the end, so earlier spans stay valid
        lines[block.start : block.end] = table_lines(root, block.source)
    return "\n".join(lines) + "\n"


def stale(text: str, root: Path | str) -> list[str]:
    """The table files whose block in `text` differs from the file's rows."""
    lines = text.splitlines()
    return [
        block.source
        for block in blocks(lines)
        if lines[block.start : block.end] != table_lines(root, block.source)
    ]
