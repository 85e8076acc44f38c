"""Shared command line of the reproduce/ scripts: run an experiment's sweep, then aggregate.

Every script is ``python reproduce/<artefact>.py [--budget B] [--no-run] [--launcher L] ...``:

1. the experiment (``configs/experiment/<name>.yaml``) is composed with the budget to learn its
   grid (methods x tasks x seeds) and its runs folder (``experiment_name``); methods without a
   ``configs/method/<id>.yaml`` are left out of the sweep and reported, their rows stay missing;
2. unless ``--no-run``: ``phbench-train -m experiment=<name> budget=<B> method=... env.task=...
   seed=... hydra.sweep.dir=<runs-root>/<experiment_name>`` (a Hydra multirun on the chosen
   launcher; complete runs are skipped and preempted ones resume, so relaunching finishes a
   sweep; nothing is launched when every run of the grid is complete);
3. read the run records under ``<runs-root>/<experiment_name>``, write the score file
   ``<scores-dir>/<experiment>_<B>.csv.gz`` and the artefact (tables or figures), and print
   which (method, task) cells are missing.

The paper experiments share one runs folder, so a run that two tables need trains once. The
scripts read records, never live training objects (design.md, Tables and figures).
"""

from __future__ import annotations

import argparse
import itertools
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.override_parser.overrides_parser import OverridesParser

from phbench.results import aggregate, records, tables
from phbench.results.aggregate import TableData
from phbench.results.records import RunRecord

REPO = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO / "configs"
LAUNCHERS = ("basic", "submitit_local", "submitit_slurm", "slurm")
# A smoke table proves the pipeline; one seed per cell keeps `make table1` within minutes.
DEFAULT_SEEDS = {"smoke": "0"}
GRID_KEYS = ("method", "env.task", "seed")

Builder = Callable[[Sequence[RunRecord], argparse.Namespace, dict], TableData]


def parser(description: str, experiment: str) -> argparse.ArgumentParser:
    """Arguments shared by every reproduce script."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--experiment", default=experiment, help="configs/experiment/<name>.yaml")
    p.add_argument("--budget", default="smoke", help="configs/budget/<name>.yaml: smoke|cpu|paper")
    p.add_argument("--no-run", action="store_true", help="only aggregate existing run records")
    p.add_argument(
        "--launcher",
        default="basic",
        choices=LAUNCHERS,
        help="hydra/launcher: basic (sequential), submitit_local, submitit_slurm or slurm "
        "(configs/hydra/launcher/slurm.yaml)",
    )
    p.add_argument("--runs-root", type=Path, default=Path("results/runs"))
    p.add_argument("--scores-dir", type=Path, default=Path("results/scores"))
    p.add_argument("--out", type=Path, default=None, help="default results/tables or figures")
    p.add_argument(
        "--reference",
        type=Path,
        default=Path("results/reference"),
        help="the paper's numbers; 'none' to leave them out",
    )
    p.add_argument("--methods", type=_ids, default=None, help="comma-separated method ids")
    p.add_argument("--tasks", type=_ids, default=None, help="comma-separated tasks")
    p.add_argument(
        "--seeds",
        default=None,
        help="Hydra sweep value, e.g. 0 or 0,1 or 'range(0,5)'; default: 0 at budget smoke, "
        "else the experiment's",
    )
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides for the sweep")
    return p


def _ids(text: str) -> tuple[str, ...]:
    return tuple(part.strip() for part in text.split(",") if part.strip())


def sweep_values(key: str, text: str) -> list[str]:
    """The values a Hydra sweep string stands for: ``a,b`` -> [a, b], ``range(0,3)`` -> 0, 1, 2."""
    override = OverridesParser.create().parse_overrides([f"{key}={text}"])[0]
    if override.is_sweep_override():
        return [str(v) for v in override.sweep_string_iterator()]
    return [override.get_value_element_as_str()]


def method_configs(config_dir: Path = CONFIG_DIR) -> set[str]:
    """Method ids that have a configs/method/<id>.yaml."""
    return {path.stem for path in (config_dir / "method").glob("*.yaml")}


@dataclass(frozen=True)
class Plan:
    """The grid of one experiment at one budget and where its records live.

    Attributes:
        experiment: Config name (configs/experiment/<experiment>.yaml); names the score file.
        experiment_name: Runs folder below the runs root (the config's ``experiment_name``).
        budget: Budget name.
        methods: Rows of the artefact, in the experiment's order.
        missing_methods: Those of `methods` without a method config (not swept, rows missing).
        tasks: Columns, in the experiment's order.
        seeds: Seeds of the sweep.
        runs_dir: ``<runs root>/<experiment_name>``.
        overrides: Remaining command-line overrides, passed to every job.
    """

    experiment: str
    experiment_name: str
    budget: str
    methods: tuple[str, ...]
    missing_methods: tuple[str, ...]
    tasks: tuple[str, ...]
    seeds: tuple[int, ...]
    runs_dir: Path
    overrides: tuple[str, ...] = ()

    @property
    def swept_methods(self) -> tuple[str, ...]:
        """The methods that are launched (those with a config)."""
        return tuple(m for m in self.methods if m not in self.missing_methods)

    def run_dirs(self) -> list[Path]:
        """Run folders of every job of the sweep (the train.yaml ``run_name`` layout)."""
        return [
            self.runs_dir / method / task / f"seed{seed}"
            for method, task, seed in itertools.product(self.swept_methods, self.tasks, self.seeds)
        ]

    def incomplete(self) -> list[Path]:
        """Run folders of the grid without summary.json (to train or to resume)."""
        return [path for path in self.run_dirs() if not records.is_complete(path)]


def make_plan(
    args: argparse.Namespace,
    config_dir: Path = CONFIG_DIR,
    default_methods: Sequence[str] = aggregate.TABLE1_METHODS,
) -> Plan:
    """Compose the experiment with the budget; apply --methods/--tasks/--seeds and overrides.

    A ``method=``, ``env.task=`` or ``seed=`` override on the command line replaces that axis of
    the experiment's grid, as it would in a plain Hydra multirun. With --no-run, an
    ``--experiment`` without a config names a runs folder (e.g. one copied back from a cluster),
    whose rows and columns are --methods (default `default_methods`) and --tasks (the paper's).
    """
    if (config_dir / "experiment" / f"{args.experiment}.yaml").exists():
        with initialize_config_dir(config_dir=str(config_dir.resolve()), version_base="1.3"):
            cfg = compose(
                "train",
                overrides=[f"experiment={args.experiment}", f"budget={args.budget}"],
                return_hydra_config=True,
            )
        params = dict(cfg.hydra.sweeper.params or {})
        grid = {key: sweep_values(key, str(params[key])) for key in GRID_KEYS if key in params}
        experiment_name = str(cfg.experiment_name)
    elif args.no_run:
        grid = {"method": list(default_methods), "env.task": list(aggregate.PAPER_TASKS)}
        grid["seed"] = ["0"]  # unused: nothing is launched
        experiment_name = args.experiment
    else:
        known = sorted(p.stem for p in (config_dir / "experiment").glob("*.yaml"))
        raise SystemExit(f"unknown experiment '{args.experiment}'; valid: {', '.join(known)}")
    rest = []
    for override in args.overrides:
        key, _, value = override.partition("=")
        if key in GRID_KEYS:
            grid[key] = sweep_values(key, value)
        elif key == "experiment_name":
            experiment_name = value
        else:
            rest.append(override)
    if args.methods:
        grid["method"] = list(args.methods)
    if args.tasks:
        grid["env.task"] = list(args.tasks)
    seed_override = any(o.partition("=")[0] == "seed" for o in args.overrides)
    if args.seeds is not None:
        grid["seed"] = sweep_values("seed", args.seeds)
    elif not seed_override and args.budget in DEFAULT_SEEDS:
        grid["seed"] = sweep_values("seed", DEFAULT_SEEDS[args.budget])
    for key in GRID_KEYS:
        if not grid.get(key):
            raise SystemExit(f"experiment {args.experiment}: no values for {key}")
    methods = tuple(grid["method"])
    available = method_configs(config_dir)
    return Plan(
        experiment=args.experiment,
        experiment_name=experiment_name,
        budget=args.budget,
        methods=methods,
        missing_methods=tuple(m for m in methods if m not in available),
        tasks=tuple(grid["env.task"]),
        seeds=tuple(int(s) for s in grid["seed"]),
        runs_dir=Path(args.runs_root) / experiment_name,
        overrides=tuple(rest),
    )


def train_command(plan: Plan, launcher: str = "basic") -> list[str]:
    """The Hydra multirun that trains every run of the plan that has a method config."""
    script = Path(sys.executable).with_name("phbench-train")
    # The console script imports phbench.train as a module, so submitit can pickle its task
    # function by reference; `python -m` would make it __main__.
    entry = [str(script)] if script.exists() else [sys.executable, "-m", "phbench.train"]
    command = [
        *entry,
        "-m",
        f"experiment={plan.experiment}",
        f"budget={plan.budget}",
        f"method={','.join(plan.swept_methods)}",
        f"env.task={','.join(plan.tasks)}",
        f"seed={','.join(str(s) for s in plan.seeds)}",
        f"experiment_name={plan.experiment_name}",
        f"hydra.sweep.dir={plan.runs_dir.resolve()}",
    ]
    if launcher != "basic":
        command.append(f"hydra/launcher={launcher}")
    return [*command, *plan.overrides]


def report_plan(plan: Plan) -> None:
    print(
        f"{plan.experiment} at budget {plan.budget}: {len(plan.methods)} methods x "
        f"{len(plan.tasks)} tasks x seeds {list(plan.seeds)} -> {plan.runs_dir}",
        flush=True,
    )
    if plan.missing_methods:
        print(
            "no method config (not trained, rows shown as missing): "
            + ", ".join(plan.missing_methods),
            flush=True,
        )


def run_sweep(args: argparse.Namespace, plan: Plan) -> None:
    """Launch the sweep unless --no-run; a failed sweep stops the script before aggregation."""
    report_plan(plan)
    if args.no_run:
        return
    if not plan.swept_methods:
        print("nothing to train: no method of the experiment has a config", flush=True)
        return
    todo = plan.incomplete()
    if not todo:
        print(f"all {len(plan.run_dirs())} runs complete; nothing to train", flush=True)
        return
    print(f"{len(todo)} of {len(plan.run_dirs())} runs to train or resume", flush=True)
    command = train_command(plan, args.launcher)
    print("+", " ".join(command), flush=True)
    subprocess.run(command, check=True)


def load(args: argparse.Namespace, plan: Plan) -> list[RunRecord]:
    """Run records of the plan's methods and tasks; writes its score file as a side effect."""
    runs = [
        run
        for run in aggregate.load_runs(args.runs_root, plan.experiment_name)
        if aggregate.run_identity(run)[:2] in set(itertools.product(plan.methods, plan.tasks))
    ]
    scores = aggregate.collect_scores(args.runs_root, plan.experiment_name)
    scores = scores[
        (scores["budget"] == plan.budget)
        & scores["method"].isin(plan.methods)
        & scores["task"].isin(plan.tasks)
    ]
    if len(scores):
        for path in aggregate.write_scores(scores, args.scores_dir, plan.experiment):
            print(f"scores: {path}")
    return runs


def reference(args: argparse.Namespace) -> dict:
    """The paper's numbers, or {} with --reference none."""
    if str(args.reference).lower() == "none":
        return {}
    return aggregate.load_reference(args.reference)


def options(plan: Plan, with_methods: bool = True) -> dict:
    """Keyword arguments of an aggregate builder: the plan's rows and columns."""
    out: dict = {"tasks": plan.tasks}
    if with_methods:
        out["methods"] = plan.methods
    return out


def write_tables(args: argparse.Namespace, plan: Plan, built: Sequence[TableData]) -> list[Path]:
    """Write each table's CSV and LaTeX and report its missing cells."""
    out = args.out or Path("results/tables")
    paths = []
    for data in built:
        if plan.missing_methods:
            data.notes.append(
                "Not trained (no method config in this checkout): "
                + ", ".join(aggregate.display_name(m) for m in plan.missing_methods)
                + "."
            )
        paths += tables.write_table(data, out)
        missing = ", ".join(f"{r}/{c}" for r, c in data.missing) or "none"
        print(f"{data.name}: budget {data.budget}; missing cells: {missing}")
    for path in paths:
        print(f"wrote {path}")
    return paths


def main(
    description: str,
    experiment: str,
    build: Callable,
    argv: list[str] | None,
    default_methods: Sequence[str] = aggregate.TABLE1_METHODS,
) -> list:
    """Parse, plan, sweep, load; then `build(runs, args, plan)` writes the artefact."""
    args = parser(description, experiment).parse_args(argv)
    plan = make_plan(args, default_methods=default_methods)
    run_sweep(args, plan)
    runs = load(args, plan)
    return build(runs, args, plan)
