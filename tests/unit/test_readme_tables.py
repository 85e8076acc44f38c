"""Copies of committed tables in a Markdown document (`phbench.report.readme`) and the script
that refreshes them (`reproduce/readme_tables.py`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from phbench.report import readme
from tests.scripts import load_script

TABLE = "Caption of the table.\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\nLegend.\n"
DOCUMENT = """# Title

Prose before.

<!-- table: results/t.md -->
| a | b |
|---|---|
| 1 | 9 |
<!-- /table -->

Prose between.

<!-- table: results/t.md -->
<!-- /table -->
Prose after.
"""


@pytest.fixture
def root(tmp_path: Path) -> Path:
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "t.md").write_text(TABLE)
    (tmp_path / "results" / "empty.md").write_text("A caption and no table.\n")
    return tmp_path


def test_refresh_copies_each_blocks_table_rows_and_keeps_the_prose(root: Path) -> None:
    assert readme.stale(DOCUMENT, root) == ["results/t.md", "results/t.md"]  # wrong, empty
    refreshed = readme.refresh(DOCUMENT, root)
    lines = refreshed.splitlines()
    spans = readme.blocks(lines)
    assert [lines[b.start : b.end] for b in spans] == [["| a | b |", "|---|---|", "| 1 | 2 |"]] * 2
    assert "Caption" not in refreshed and "Legend" not in refreshed  # rows only
    prose = [x for x in DOCUMENT.splitlines() if not x.startswith("|")]
    assert [x for x in lines if not x.startswith("|")] == prose
    assert readme.stale(refreshed, root) == [] and readme.refresh(refreshed, root) == refreshed


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<!-- table: results/t.md -->\n| x |\n", "never closed"),
        ("<!-- table: results/t.md -->\n<!-- table: results/t.md -->\n", "inside another"),
        ("| x |\n<!-- /table -->\n", "line 2: <!-- /table --> without an opening marker"),
        ("<!-- table: results/none.md -->\n<!-- /table -->\n", "results/none.md, which does not"),
        ("<!-- table: results/empty.md -->\n<!-- /table -->\n", "holds no Markdown table"),
        ("<!-- table:results/t.md -->\n<!-- /table -->\n", "line 1: .* is no marker"),
        ("<!-- table: ../t.md -->\n<!-- /table -->\n", "give a path inside"),
    ],
)
def test_a_broken_block_is_refused_naming_where(root: Path, text: str, message: str) -> None:
    with pytest.raises(readme.ReadmeError, match=message):
        readme.refresh(text, root)


def test_the_script_checks_then_refreshes_in_place(root: Path, capsys) -> None:
    script = load_script("readme_tables")
    document = root / "README.md"
    document.write_text(DOCUMENT)
    args = ["--readme", str(document), "--root", str(root)]
    assert script.main([*args, "--check"]) == 1
    assert "stale" in capsys.readouterr().out and document.read_text() == DOCUMENT  # untouched
    assert script.main(args) == 0
    assert script.main([*args, "--check"]) == 0
    assert document.read_text() == readme.refresh(DOCUMENT, root)
    (root / "results" / "t.md").unlink()
    assert script.main(args) == 1
    assert "does not exist" in capsys.readouterr().err
