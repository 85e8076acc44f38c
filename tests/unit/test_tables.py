"""Aggregation of fixture runs into tables, compared with golden CSV/LaTeX files."""

import io
import sys
from pathlib import Path

import pandas as pd
import pytest

from phbench.report import artefacts, catalog, render
from phbench.rundir import records
from tests.fixtures import runs as fixture
from tests.scripts import load_script

REPO = Path(__file__).resolve().parents[2]
GOLDEN = REPO / "tests" / "golden"
REFERENCE = REPO / "results" / "reference"


@pytest.fixture(scope="module")
def rendered(runs_root: Path) -> dict:
    return {data.name: data for data in fixture.fixture_tables(runs_root, REFERENCE)}


@pytest.fixture(scope="module")
def chosen(runs_root: Path, tmp_path_factory: pytest.TempPathFactory):
    return fixture.fixture_selection(runs_root, tmp_path_factory.mktemp("scores"))


def _read(csv_text: str) -> pd.DataFrame:
    return pd.read_csv(io.StringIO(csv_text), comment="#", dtype=str, keep_default_na=False)


@pytest.mark.parametrize(
    "name",
    [
        "table1_returns",
        "table1_imagined",
        "table2_phase_volume",
        "table3_energy",
        "ablations",
        "runs",
    ],
)
def test_table_matches_golden(rendered: dict, tmp_path: Path, name: str) -> None:
    paths = render.write_table(rendered[name], tmp_path)
    for path in paths:
        assert path.read_text() == (GOLDEN / path.name).read_text(), path.name
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"{name}.{suffix}" for suffix in render.FORMATS
    )


def test_missing_cells_are_marked_not_averaged(rendered: dict) -> None:
    table = _read(render.to_csv(rendered["table1_returns"])).set_index(["id", "statistic"])
    dreamer = table.loc[("dreamerv3", "ours: best of seeds (the paper's statistic)")]
    assert dreamer["Walker-W"] == "--" and dreamer["Avg"] == "--"
    # hrssm has only a run of another budget: every cell of ours is missing.
    assert (
        table.loc[("hrssm", "ours: best of seeds (the paper's statistic)")]["Cheetah-Run"] == "--"
    )
    assert ("dreamerv3", "walker_walk") in rendered["table1_returns"].missing
    # The incomplete seed 1 of PH-Dreamer on walker_walk is left out: one seed, its return.
    cell = rendered["table1_returns"].cell("ph_dreamer", "best", "walker_walk")
    assert cell["n"] == 1 and cell["value"] == fixture.final_return("ph_dreamer", "walker_walk", 0)
    tex = render.to_latex(rendered["table1_returns"])
    assert "DreamerV3 / Walker-W" in tex and "& -- &" in tex
    assert "\\resizebox{\\linewidth}{!}{%\n\\begin{tabular}" in tex and "\\end{tabular}}" in tex


def test_fewer_than_three_seeds_print_the_count_not_an_interval(rendered: dict) -> None:
    table = _read(render.to_csv(rendered["table1_returns"])).set_index(["id", "statistic"])
    t = table.loc[("r2dreamer", "ours: mean [95% t CI]")]
    assert t["Cheetah-Run"] == "405.0 (n=2)" and "[" not in "".join(t)
    assert table.loc[("ph_dreamer", "ours: mean [95% t CI]")]["Walker-W"] == "650.0 (n=1)"
    assert not any("IQM" in label for _, label in table.index)  # no cell has 5 seeds
    three = render.format_cell(
        {"status": "ok", "value": 1.0, "std": float("nan"), "low": 0.5, "high": 1.5, "n": 3},
        1,
        interval=True,
    )
    assert three == "1.0 [0.5, 1.5]"


def test_a_value_that_rounds_to_zero_prints_without_a_sign() -> None:
    tiny = {"status": "ok", "value": -1e-12, "std": float("nan"), "low": -0.004, "high": 0.3}
    assert render.format_cell({**tiny, "n": 3}, 2) == "0.00 [0.00, 0.30]"
    assert render.format_cell({**tiny, "value": -0.006, "n": 3}, 2) == "-0.01 [0.00, 0.30]"


def test_paper_numbers_in_paper_rows(rendered: dict) -> None:
    table = _read(render.to_csv(rendered["table1_returns"])).set_index(["id", "statistic"])
    paper = table.loc[("ph_dreamer", "paper: best of seeds")]
    # Avg: the paper's numbers averaged over this table's two tasks, not its six-task 789.2.
    assert (paper["Cheetah-Run"], paper["Walker-W"], paper["Avg"]) == ("798.6", "967.2", "882.9")
    imagined = _read(render.to_csv(rendered["table1_imagined"])).set_index(["id", "statistic"])
    assert imagined.loc[("r2dreamer", "paper"), "Cheetah-Run"] == "594.8 ± 77.3"
    energy = _read(render.to_csv(rendered["table3_energy"])).set_index(["id", "statistic"])
    assert energy.loc[("ph_dreamer", "paper"), "TEC vs R2 (%)"] == "-7.80"
    phase = _read(render.to_csv(rendered["table2_phase_volume"])).set_index(["id", "statistic"])
    assert phase.loc[("cheetah_run", "paper"), "Delta S (%)"] == "7.35"


def test_caption_states_what_was_run_and_not_a_reproduction(rendered: dict) -> None:
    caption = render.caption(rendered["table1_returns"])
    assert "budget 'smoke'" in caption and "1,000 env frames" in caption
    assert "model 'tiny'" in caption and "train ratio 16" in caption
    assert "1-2 seed(s) per cell" in caption and "NOT the paper's protocol" in caption


def test_best_is_bold_per_column_and_direction(rendered: dict) -> None:
    assert render.bold_cells(rendered["table1_returns"]) == {
        ("ph_dreamer", "cheetah_run"),
        ("ph_dreamer", "walker_walk"),
        ("ph_dreamer", "avg"),
    }
    assert render.bold_cells(rendered["table2_phase_volume"]) == {
        ("cheetah_run", "ph_dreamer"),
        ("walker_domain", "ph_dreamer"),
    }
    assert render.bold_cells(rendered["table3_energy"]) == {
        ("ph_dreamer", "tec"),
        ("ph_dreamer", "msj"),
    }


def test_table3_normalisation_on_fixture(rendered: dict) -> None:
    # Fixture energies scale as 1.0 (R2) vs 0.9 (PH) on every task: -10% for both metrics.
    data = rendered["table3_energy"]
    assert data.cell("r2dreamer", "ours", "tec")["value"] == pytest.approx(100.0)
    assert data.cell("ph_dreamer", "ours", "tec_change")["value"] == pytest.approx(-10.0)
    assert data.cell("ph_dreamer", "ours", "msj")["value"] == pytest.approx(90.0)
    assert data.cell("dreamerv3", "ours", "tec")["status"] == "missing"


def test_display_names_come_from_the_method_configs(rendered: dict) -> None:
    assert catalog.display_name("ph_dreamer_wo_explicit") == "PH-Dreamer w/o Explicit"
    assert rendered["table1_returns"].row_labels["r2dreamer"] == catalog.display_name("r2dreamer")


def test_corrupt_run_is_named(tmp_path: Path) -> None:
    run = fixture.make_runs(tmp_path) / fixture.EXPERIMENT / "r2dreamer" / "cheetah_run" / "seed0"
    (run / "eval.csv").write_text("garbage\n")
    with pytest.raises(records.RecordError, match=str(run / "eval.csv")):
        fixture.fixture_selection(tmp_path, tmp_path / "scores")


def test_figures_written_as_png_and_pdf(chosen, tmp_path: Path) -> None:
    paths = artefacts.write_figures(chosen, tmp_path, fixture.TASKS)
    names = sorted(p.name for p in paths)
    stems = [
        "energy_alignment",
        "energy_vs_return_cheetah_run",
        "energy_vs_return_walker_walk",
        "learning_curves",
        "phase_space_cheetah_run",
        "phase_space_walker_walk",
    ]
    assert names == sorted(f"{s}.{e}" for s in stems for e in ("pdf", "png"))
    assert sorted(p.name for p in tmp_path.iterdir()) == names  # no temp files left
    for path in paths:
        head = path.read_bytes()[:8]
        assert head.startswith(b"%PDF") if path.suffix == ".pdf" else head == b"\x89PNG\r\n\x1a\n"


def test_reproduce_table1_no_run_matches_golden(
    runs_root: Path, tmp_path: Path, monkeypatch
) -> None:
    script = load_script("table1")
    argv = [
        "--no-run",
        "--experiment",
        fixture.EXPERIMENT,
        "--runs-root",
        str(runs_root),
        "--budget",
        fixture.BUDGET,
        "--scores-dir",
        str(tmp_path / "scores"),
        "--out",
        str(tmp_path / "tables"),
        "--reference",
        str(REFERENCE),
        "--methods",
        "dreamerv3,hrssm,r2dreamer,ph_dreamer",
        "--tasks",
        ",".join(fixture.TASKS),
    ]
    script.main(argv)
    for name in ("table1_returns", "table1_imagined"):
        assert (tmp_path / "tables" / f"{name}.tex").read_text() == (
            GOLDEN / f"{name}.tex"
        ).read_text()
    assert [p.name for p in (tmp_path / "scores").iterdir()] == [fixture.EXPERIMENT]
    sweep = sys.modules["_sweep"]
    plan = sweep.make_plan(
        sweep.parser("", "table1").parse_args(["--budget", "paper", "--runs-root", str(tmp_path)])
    )
    command = sweep.multirun_command(plan, "submitit_slurm")
    assert command[command.index("-m") :][:3] == ["-m", "experiment=table1", "budget=paper"]
    assert command[-1] == "hydra/launcher=submitit_slurm"


def test_learning_curves_draw_the_baselines_and_where_stage2_begins() -> None:
    """Each panel gets a horizontal line at the random and the zero policy's mean return on its
    task, and panels with PH-Dreamer a vertical line where its stage 2 begins."""
    from phbench.report.figures.curves import learning_curves_figure

    rows = pd.DataFrame(
        [
            (method, "walker_stand", seed, frames, 0, 100.0 + frames / 10 + seed)
            for method in ("r2dreamer", "ph_dreamer", "dreamerv3")
            for seed in (0, 1)
            for frames in (0, 1000, 2000)
        ],
        columns=["method", "task", "seed", "env_frames", "episode", "return"],
    )
    baselines = pd.DataFrame(
        [("walker_stand", "random", e, 140.0 + 2 * e) for e in range(3)]
        + [("walker_stand", "zero", e, 110.0) for e in range(3)],
        columns=["task", "policy", "episode", "return"],
    )
    panels = [
        ("with PH", "walker_stand", ["r2dreamer", "ph_dreamer"]),
        ("without", "walker_stand", ["dreamerv3"]),
    ]
    fig = learning_curves_figure(
        rows, panels, "t", policy_returns=baselines, stage2_frames={"walker_stand": 1600.0}
    )
    with_ph, without = fig.axes[:2]

    def flat_lines(ax, axis: int) -> list[float]:
        lines = [line.get_xydata() for line in ax.get_lines()]
        return sorted(
            float(xy[0, axis])
            for xy in lines
            if len(xy) == 2 and xy[0, 1 - axis] != xy[1, 1 - axis] and xy[0, axis] == xy[1, axis]
        )

    assert flat_lines(with_ph, 1) == [110.0, 142.0] == flat_lines(without, 1)
    assert flat_lines(with_ph, 0) == [1600.0] and flat_lines(without, 0) == []
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert (
        "random policy (mean of 3 episodes)" in legend and "PH-Dreamer's stage 2 begins" in legend
    )
    # Without baselines, no horizontal lines and no policy in the legend.
    bare = learning_curves_figure(rows, panels, "t", stage2_frames={"walker_stand": 1600.0})
    assert all(flat_lines(ax, 1) == [] for ax in bare.axes[:2])
    assert not any("policy" in t.get_text() for t in bare.legends[0].get_texts())
