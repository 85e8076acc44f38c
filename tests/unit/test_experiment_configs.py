"""Experiment configs compose with every budget, and the reproduce scripts sweep what exists."""

import sys
from argparse import Namespace
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tests.scripts import load_script

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"
EXPERIMENTS = sorted(p.stem for p in (CONFIGS / "experiment").glob("*.yaml"))
BUDGETS = sorted(p.stem for p in (CONFIGS / "budget").glob("*.yaml"))
METHOD_IDS = {
    "ph_dreamer",
    "r2dreamer",
    "dreamerv3",
    "dreamer_pro",
    "dreamer_infonce",
    "hrssm",
    "ph_dreamer_wo_implicit",
    "ph_dreamer_wo_explicit",
    "ph_dreamer_no_freeze",
    "ph_dreamer_coupled",
}
PAPER_TASKS = [
    "cheetah_run",
    "walker_stand",
    "reacher_easy",
    "hopper_hop",
    "walker_walk",
    "walker_run",
]


@pytest.fixture(scope="module")
def sweep():
    return load_script("_sweep")


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose("train", overrides=overrides, return_hydra_config=True)


def _args(experiment: str, budget: str, **kw) -> Namespace:
    base = dict(
        experiment=experiment,
        budget=budget,
        no_run=False,
        methods=None,
        tasks=None,
        seeds=None,
        runs_root=Path("results/runs"),
        overrides=[],
    )
    return Namespace(**(base | kw))


def test_paper_experiments_exist() -> None:
    assert {"table1", "table2", "table3", "ablations", "ci_smoke"} <= set(EXPERIMENTS)


@pytest.mark.parametrize("budget", BUDGETS)
@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_composes_with_budget_and_keeps_its_model(experiment: str, budget: str) -> None:
    alone = _compose([f"budget={budget}"])
    cfg = _compose([f"experiment={experiment}", f"budget={budget}"])
    # The budget picks the model and the training sizes; an experiment only picks the grid.
    assert cfg.model == alone.model and cfg.train == alone.train and cfg.budget == alone.budget
    assert cfg.budget.name == budget
    assert cfg.hydra.mode.name == "MULTIRUN"
    assert cfg.experiment_name not in ("adhoc", None)
    assert cfg.hydra.sweep.dir == f"results/runs/{cfg.experiment_name}"
    # One folder per job: method/task/seed, below the experiment's folder.
    assert cfg.hydra.sweep.subdir == f"{cfg.method.name}/{cfg.env.task}/seed{cfg.seed}"
    params = cfg.hydra.sweeper.params
    assert set(params) == {"method", "env.task", "seed"}, "grid axes are set once, here"


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_sweep_grid_names_known_methods_and_tasks(sweep, experiment: str) -> None:
    plan = sweep.make_plan(_args(experiment, "paper"))
    assert set(plan.methods) <= METHOD_IDS and len(set(plan.methods)) == len(plan.methods)
    assert set(plan.tasks) <= set(PAPER_TASKS)
    # Missing configs are exactly the methods without a file; the sweep trains only the others.
    on_disk = {p.stem for p in (CONFIGS / "method").glob("*.yaml")}
    assert set(plan.missing_methods) == set(plan.methods) - on_disk
    assert set(plan.swept_methods) == set(plan.methods) & on_disk
    command = sweep.multirun_command(plan, "submitit_slurm")
    method_arg = next(a for a in command if a.startswith("method="))
    assert method_arg == "method=" + ",".join(plan.swept_methods)
    assert all(m not in method_arg.split("=")[1].split(",") for m in plan.missing_methods)


@pytest.mark.parametrize("experiment", ["table1", "table2", "table3", "ablations"])
def test_paper_experiments_use_paper_tasks_five_seeds(sweep, experiment: str) -> None:
    plan = sweep.make_plan(_args(experiment, "paper"))
    assert list(plan.tasks) == PAPER_TASKS
    assert plan.seeds == (0, 1, 2, 3, 4)


def test_table_method_sets(sweep) -> None:
    rows = {
        e: sweep.make_plan(_args(e, "paper")).methods for e in ("table1", "table3", "ablations")
    }
    assert len(rows["table1"]) == 6 and "ph_dreamer_wo_implicit" not in rows["table1"]
    assert "dreamer_infonce" not in rows["table3"] and len(rows["table3"]) == 7
    assert set(rows["ablations"]) == {
        "r2dreamer",
        "ph_dreamer",
        "ph_dreamer_wo_implicit",
        "ph_dreamer_wo_explicit",
    }
    assert set(sweep.make_plan(_args("table2", "paper")).methods) == {"r2dreamer", "ph_dreamer"}


def test_smoke_default_is_one_seed_and_cli_replaces_axes(sweep) -> None:
    assert sweep.make_plan(_args("table1", "smoke")).seeds == (0,)
    plan = sweep.make_plan(
        _args(
            "table1",
            "cpu",
            overrides=["seed=range(1,3)", "env.task=walker_walk", "budget.env_frames=100"],
        )
    )
    assert plan.seeds == (1, 2) and plan.tasks == ("walker_walk",)
    assert plan.overrides == ("budget.env_frames=100",)
    assert sweep.make_plan(_args("table1", "cpu", seeds=(0, 3))).seeds == (0, 3)
    # At smoke the one-seed default yields to seeds asked for on the command line.
    assert sweep.make_plan(_args("table1", "smoke", overrides=["seed=0,1"])).seeds == (0, 1)
    assert sweep.make_plan(_args("table1", "smoke", seeds=(2,))).seeds == (2,)


def test_multirun_command_writes_into_the_runs_root(sweep, tmp_path: Path) -> None:
    plan = sweep.make_plan(_args("ci_smoke", "smoke", runs_root=tmp_path))
    command = sweep.multirun_command(plan, "submitit_local")
    assert f"hydra.sweep.dir={(tmp_path / 'ci_smoke').resolve()}" in command
    assert "hydra/launcher=submitit_local" in command and "budget=smoke" in command
    expected = {
        tmp_path / "ci_smoke" / m / t / "seed0" for m in plan.swept_methods for t in plan.tasks
    }
    assert set(plan.run_dirs()) == expected


def test_complete_runs_are_not_relaunched(sweep, tmp_path: Path) -> None:
    plan = sweep.make_plan(_args("ci_smoke", "smoke", runs_root=tmp_path))
    first = plan.runs()[0]
    _complete(plan.run_folder(first))
    assert first not in plan.incomplete() and len(plan.incomplete()) == len(plan.run_dirs()) - 1


def _complete(run_dir: Path) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "summary.json").write_text('{"status": "complete"}')


def test_basic_launcher_trains_each_incomplete_run_in_its_multirun_folder(
    sweep, tmp_path: Path
) -> None:
    overrides = ["budget.env_frames=100"]
    plan = sweep.make_plan(_args("ci_smoke", "smoke", runs_root=tmp_path, overrides=overrides))
    done, *todo = plan.runs()
    _complete(plan.run_folder(done))
    jobs = sweep.local_jobs(plan, threads=2)
    assert [job.key for job in jobs] == todo and len(todo) == 3  # the complete run is skipped
    entry = len(sweep.train_entry())
    for job, (method, task, seed) in zip(jobs, todo, strict=True):
        assert job.log == plan.runs_dir / "logs" / f"{method}_{task}_seed{seed}.log"
        cfg = _compose(job.command[entry:])
        assert cfg.hydra.mode.name == "RUN"
        assert (cfg.method.name, cfg.env.task, cfg.seed) == (method, task, seed)
        assert cfg.budget.name == "smoke" and cfg.budget.env_frames == 100
        assert cfg.torch_threads == 2 and cfg.experiment_name == "ci_smoke"
        # The folder the grid's multirun gives this run, and the one its jobs are judged by.
        multirun = _compose(
            [
                "experiment=ci_smoke",
                "budget=smoke",
                f"method={method}",
                f"env.task={task}",
                f"seed={seed}",
                f"hydra.sweep.dir={plan.runs_dir.resolve()}",
            ]
        )
        folder = Path(multirun.hydra.sweep.dir) / multirun.hydra.sweep.subdir
        assert Path(cfg.hydra.run.dir) == folder == plan.run_folder((method, task, seed)).resolve()
        assert not job.done()
        _complete(folder)
        assert job.done()


def test_basic_launcher_reports_a_failed_run_and_still_builds_the_artefact(
    sweep, tmp_path: Path, monkeypatch, capsys
) -> None:
    """Stand-in trainings: one fails, the others write a complete summary into their folder."""
    plan = sweep.make_plan(_args("ci_smoke", "smoke", runs_root=tmp_path))
    broken = plan.runs()[1]

    def fake_train(experiment, run, runs_dir, overrides):
        folder = plan.run_folder(run)
        code = (
            "raise SystemExit(3)"
            if run == broken
            else f"import pathlib; p = pathlib.Path({str(folder)!r}); p.mkdir(parents=True); "
            "(p / 'summary.json').write_text('{\"status\": \"complete\"}')"
        )
        return [sys.executable, "-c", code]

    monkeypatch.setattr(sweep, "train_command", fake_train)
    monkeypatch.setattr(sweep, "load", lambda args, plan: "selection")
    built = []
    argv = ["--experiment", "ci_smoke", "--budget", "smoke", "--runs-root", str(tmp_path)]
    with pytest.raises(SystemExit) as failed:
        sweep.main("", "ci_smoke", lambda *given: built.append(given), [*argv, "--jobs", "2"])
    assert failed.value.code == 1
    assert len(built) == 1 and built[0][0] == "selection"  # the artefact, from what is complete
    assert plan.incomplete() == [broken]
    assert sorted(p.name for p in (plan.runs_dir / "logs").iterdir()) == sorted(
        f"{sweep.job_name(run)}.log" for run in plan.runs()
    )
    err = capsys.readouterr().err
    assert f"failed runs: {sweep.job_name(broken)}" in err


@pytest.mark.parametrize("launcher", ["submitit_local", "submitit_slurm", "slurm"])
def test_submitit_logs_stay_outside_run_folders(launcher: str) -> None:
    cfg = _compose(["experiment=ci_smoke", "budget=smoke", f"hydra/launcher={launcher}"])
    folder = OmegaConf.to_container(cfg.hydra.launcher, resolve=False)["submitit_folder"]
    assert folder == "${hydra.sweep.dir}/.submitit/%j"


def test_slurm_launcher_requeues() -> None:
    cfg = _compose(["experiment=table1", "budget=paper", "hydra/launcher=slurm"])
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert launcher.max_num_timeout > 0 and launcher.gpus_per_node == 1
