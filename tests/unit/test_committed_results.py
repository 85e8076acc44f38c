"""What is committed under results/ agrees with itself: every table folder
(results/tables/<experiment>/<budget>) is what the committed scores give, byte for byte, and the
README's copies are those tables. A change to how a number is computed or printed fails here
until `make tables-from-records` has rebuilt the tables and they are committed; so does a score
folder committed without the tables it changes. Figures are not compared: their bytes depend on
the installed matplotlib and fonts as well as on the code."""

from __future__ import annotations

from pathlib import Path

import pytest

from phbench.report import artefacts, catalog, paired_report, readme, selection
from tests.helpers import REPO

RESULTS = REPO / "results"
TABLE_EXTENSIONS = (".csv", ".md", ".tex")


def is_paired(folder: Path) -> bool:
    """A paired experiment's tables (`phbench.report.paired_report`), not a grid's."""
    name = folder.parent.name
    return name in catalog.experiment_names() and bool(catalog.experiment(name).paired)


ALL_FOLDERS = sorted(path for path in (RESULTS / "tables").glob("*/*") if path.is_dir())
TABLE_FOLDERS = [folder for folder in ALL_FOLDERS if not is_paired(folder)]
PAIRED_FOLDERS = [folder for folder in ALL_FOLDERS if is_paired(folder)]


def test_there_are_committed_tables() -> None:
    assert (RESULTS / "tables" / "cpu_study" / "cpu") in TABLE_FOLDERS


@pytest.mark.parametrize(
    "folder", TABLE_FOLDERS, ids=[str(p.relative_to(RESULTS)) for p in TABLE_FOLDERS]
)
def test_committed_tables_are_what_the_committed_scores_give(folder: Path, tmp_path: Path) -> None:
    experiment, budget = folder.parent.name, folder.name
    chosen = selection.load(
        RESULTS / "scores", experiment, budget, artefacts.grid_tasks(experiment)
    )
    built = artefacts.build_tables(
        chosen, reference_dir=RESULTS / "reference", policies_dir=RESULTS / "trivial_policies"
    )
    rebuilt = {path.name: path.read_text() for path in artefacts.write_tables(built, tmp_path)}
    # Only the report's tables: a folder may also hold another script's (the pilot's pilot.csv).
    committed = {
        path.name: path.read_text()
        for path in folder.iterdir()
        if path.stem in artefacts.TABLES and path.suffix in TABLE_EXTENSIONS
    }
    assert sorted(rebuilt) == sorted(committed)
    stale = [name for name in rebuilt if rebuilt[name] != committed[name]]
    assert stale == [], f"{folder}: rebuilt from results/scores these differ: {stale}"


@pytest.mark.parametrize(
    "folder", PAIRED_FOLDERS, ids=[str(p.relative_to(RESULTS)) for p in PAIRED_FOLDERS]
)
def test_committed_paired_tables_are_what_the_committed_records_give(
    folder: Path, tmp_path: Path
) -> None:
    experiment = catalog.experiment(folder.parent.name)
    scores = RESULTS / "scores" / experiment.experiment_name / folder.name
    written = paired_report.write(
        scores, experiment.paired, tmp_path / "tables", tmp_path / "figures", experiment
    )
    rebuilt = {p.name: p.read_text() for p in written if p.suffix in TABLE_EXTENSIONS}
    committed = {p.name: p.read_text() for p in folder.iterdir() if p.suffix in TABLE_EXTENSIONS}
    assert rebuilt == committed


def test_the_readme_copies_are_the_committed_tables() -> None:
    assert readme.stale((REPO / "README.md").read_text(encoding="utf-8"), REPO) == []
