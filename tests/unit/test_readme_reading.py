"""Every number a README reading quotes is in a committed table of the folder its opening comment
names (`<!-- reading: ... results/tables/<experiment>/<budget>/ ... -->`), so a reading cannot
drift from the numbers."""

from __future__ import annotations

import re

import pytest

from tests.helpers import REPO

READING = re.compile(r"<!-- reading:(.*?)-->(.*?)<!-- /reading -->", re.DOTALL)
FOLDER = re.compile(r"results/tables/[\w.-]+/[\w.-]+/")
# Decimal numbers: counts (3 seeds, 2 of 10, 95%, seeds 0-1, section numbers) are words here.
NUMBER = re.compile(r"(?<![\w.§])-?\d+\.\d+(?![\w.])")
READINGS = READING.findall((REPO / "README.md").read_text(encoding="utf-8"))


def test_the_readme_has_the_cpu_study_reading() -> None:
    assert any("results/tables/cpu_study/cpu/" in comment for comment, _ in READINGS)


@pytest.mark.parametrize("comment, reading", READINGS, ids=lambda x: x.strip()[:40])
def test_every_number_of_a_reading_is_in_a_committed_table(comment: str, reading: str) -> None:
    (folder,) = FOLDER.findall(comment)
    quoted = NUMBER.findall(reading)
    assert len(quoted) >= 5
    tables = sorted((REPO / folder).glob("*.md"))
    assert tables, f"no tables in {folder}"
    found = set(NUMBER.findall(" ".join(p.read_text(encoding="utf-8") for p in tables)))
    missing = [number for number in quoted if number not in found]
    assert missing == [], f"numbers of the README reading in no table of {folder}: {missing}"
