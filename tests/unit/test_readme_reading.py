"""Every number the README's reading of the cpu study quotes is in a committed table of the
study (results/tables/cpu_study/cpu/*.md), so the reading cannot drift from the numbers."""

from __future__ import annotations

import re

from tests.helpers import REPO

TABLES = REPO / "results" / "tables" / "cpu_study" / "cpu"
READING = re.compile(r"<!-- reading:.*?-->(.*?)<!-- /reading -->", re.DOTALL)
# Decimal numbers: counts (3 seeds, 2 of 10, 95%, seeds 0-1, section numbers) are words here.
NUMBER = re.compile(r"(?<![\w.§])-?\d+\.\d+(?![\w.])")


def test_every_number_of_the_reading_is_in_a_committed_table() -> None:
    (reading,) = READING.findall((REPO / "README.md").read_text(encoding="utf-8"))
    quoted = NUMBER.findall(reading)
    assert len(quoted) >= 10
    text = " ".join(p.read_text(encoding="utf-8") for p in sorted(TABLES.glob("*.md")))
    found = set(NUMBER.findall(text))
    missing = [number for number in quoted if number not in found]
    assert missing == [], f"numbers of the README reading in no committed table: {missing}"
