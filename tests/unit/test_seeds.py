"""One seeds syntax: 0,1,2 and 0-4 and their combinations, on every reproduce/ script."""

from __future__ import annotations

import pytest

from phbench.seeds import FORMS, parse_seeds
from tests.scripts import load_script


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("3", (3,)),
        ("0,1,2", (0, 1, 2)),
        ("0-4", (0, 1, 2, 3, 4)),
        ("0-2,5", (0, 1, 2, 5)),
        ("5, 1-2", (5, 1, 2)),  # the order given
        ("0-2,1", (0, 1, 2)),  # each seed once
        ("7-7", (7,)),
    ],
)
def test_each_form_names_its_seeds(text, expected) -> None:
    assert parse_seeds(text) == expected


@pytest.mark.parametrize("text", ["", "a", "4-0", "1,,2", "range(0,3)", "-1", "0-", "1.5"])
def test_bad_input_is_refused_naming_the_part_and_the_forms(text) -> None:
    with pytest.raises(ValueError) as error:
        parse_seeds(text)
    assert FORMS in str(error.value) and "\n" not in str(error.value)


# (script, its parser with the arguments it needs, the option that takes seeds)
SCRIPTS = {
    "study": (lambda m: m.parser(), "--seeds"),
    "report": (lambda m: m.parser(), "--seeds"),
    "paired": (lambda m: m.parser(), "--parents"),
    "_sweep": (lambda m: m.parser("table", "table1"), "--seeds"),
}


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_every_script_reads_seeds_alike(script, capsys) -> None:
    make, option = SCRIPTS[script]
    parser = make(load_script(script))
    parsed = vars(parser.parse_args([option, "0-2,5"]))
    assert parsed[option.removeprefix("--")] == (0, 1, 2, 5)
    with pytest.raises(SystemExit) as stopped:
        parser.parse_args([option, "0-x"])
    assert stopped.value.code == 2
    assert FORMS in capsys.readouterr().err
