"""Shared command line of the reproduce/ scripts: run an experiment's sweep, then report.

Every script is ``python reproduce/<artefact>.py [--budget B] [--no-run] [--launcher L] ...``:

1. the experiment (``configs/experiment/<name>.yaml``) gives the grid (methods x tasks x seeds)
   and its runs folder (``experiment_name``); methods without a ``configs/method/<id>.yaml``
   are left out of the sweep and reported, their rows stay missing;
2. unless ``--no-run``, the grid's runs without summary.json are trained (preempted ones
   resume; nothing is launched when every run is complete) into
   ``<runs-root>/<experiment_name>/<method>/<task>/seed<k>``. With ``--launcher basic`` (the
   default) each is one job, ``phbench-train experiment=<name> budget=<B> method=<m>
   env.task=<t> seed=<s> ...`` (`_jobs.train_command`, as reproduce/study.py trains), --jobs at
   a time, logging to ``<runs-root>/<experiment_name>/logs/``: a failed job is reported and the
   artefact is still written from what is complete, with exit status 1; SIGTERM is passed on to
   the jobs (they checkpoint), nothing is written, and the script exits 143 (the same command
   resumes). The cluster launchers get one Hydra multirun of the grid, ``phbench-train -m ...
   hydra.sweep.dir=<runs-root>/<experiment_name> hydra/launcher=<L>``. Without --budget,
   training uses the experiment's own budget, else smoke;
3. the complete runs under ``<runs-root>/<experiment_name>`` are exported to compact scores in
   ``<scores-dir>/<experiment_name>/<budget>/`` and the artefact is built from those scores
   (`phbench.report.artefacts`): the committed scores alone rebuild it on a fresh clone. Without
   --budget, the budget is the one the scores hold. --seeds filters what is loaded.

Nothing found for the experiment and budget: one line on stderr, exit status 1, nothing written.
The paper experiments share one runs folder, so a run that two tables need trains once.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import os
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from _jobs import Job, Pool, Schedule, job_name, positive_jobs, train_command, train_entry

from phbench import paths
from phbench.report import artefacts, catalog
from phbench.report.selection import Selection, SelectionError
from phbench.report.tabledata import TableData
from phbench.rundir import records
from phbench.rundir.records import RecordError
from phbench.seeds import seeds_argument

REPO = Path(__file__).resolve().parents[1]
LAUNCHERS = ("basic", "submitit_local", "submitit_slurm", "slurm")
# A smoke table proves the pipeline; one seed per cell keeps `make table1` within minutes.
DEFAULT_SEEDS = {"smoke": (0,)}
GRID_KEYS = catalog.GRID_KEYS
sweep_values = catalog.sweep_values


def parser(description: str, experiment: str) -> argparse.ArgumentParser:
    """Arguments shared by every reproduce script."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--experiment", default=experiment, help="configs/experiment/<name>.yaml")
    p.add_argument(
        "--budget",
        default=None,
        help="configs/budget/<name>.yaml: smoke|cpu|paper; default: to train, the "
        "experiment's own budget or smoke; to report, the budget the scores hold",
    )
    p.add_argument("--no-run", action="store_true", help="only aggregate existing run records")
    p.add_argument(
        "--launcher",
        default="basic",
        choices=LAUNCHERS,
        help="basic (local jobs, --jobs at a time), or a Hydra multirun on hydra/launcher "
        "submitit_local, submitit_slurm or slurm (configs/hydra/launcher/slurm.yaml)",
    )
    p.add_argument(
        "--jobs", type=positive_jobs, default=1, help="runs at once with --launcher basic"
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (torch_threads, OMP_NUM_THREADS) per run with --launcher basic",
    )
    p.add_argument("--runs-root", type=Path, default=Path("results/runs"))
    p.add_argument("--scores-dir", type=Path, default=Path("results/scores"))
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="default results/tables|figures/<experiment_name>/<budget>",
    )
    p.add_argument(
        "--force", action="store_true", help="replace a table even if it holds more numbers"
    )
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
        type=seeds_argument,
        help="e.g. 0 or 0,1 or 0-4 or 0-2,5: the seeds trained and the only ones loaded; "
        "default: train 0 at budget smoke, else the experiment's; load all",
    )
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides for the sweep")
    return p


def _ids(text: str) -> tuple[str, ...]:
    return tuple(part.strip() for part in text.split(",") if part.strip())


def method_configs(config_dir: Path = paths.CONFIG_DIR) -> set[str]:
    """Method ids that have a configs/method/<id>.yaml."""
    return {path.stem for path in (config_dir / "method").glob("*.yaml")}


@dataclass(frozen=True)
class Plan:
    """The grid of one experiment at one budget and where its records live.

    Attributes:
        experiment: Config name (configs/experiment/<experiment>.yaml); names the score file.
        experiment_name: Runs folder below the runs root (the config's ``experiment_name``).
        budget: Budget name of the training runs.
        methods: Rows of the artefact, in the experiment's order.
        missing_methods: Those of `methods` without a method config (not swept, rows missing).
        tasks: Columns, in the experiment's order.
        seeds: Seeds of the sweep.
        runs_dir: ``<runs root>/<experiment_name>``.
        overrides: Remaining command-line overrides, passed to every job.
        loaded_seeds: The seeds asked for on the command line (only those are loaded), or
            None (every seed the scores hold).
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
    loaded_seeds: tuple[int, ...] | None = None

    @property
    def swept_methods(self) -> tuple[str, ...]:
        """The methods that are launched (those with a config)."""
        return tuple(m for m in self.methods if m not in self.missing_methods)

    def runs(self) -> list[tuple[str, str, int]]:
        """(method, task, seed) of every run of the sweep, method by method."""
        return list(itertools.product(self.swept_methods, self.tasks, self.seeds))

    def run_dirs(self) -> list[Path]:
        """Run folders of every run of the sweep (the train.yaml ``run_name`` layout)."""
        return [records.run_folder(self.runs_dir, *run) for run in self.runs()]

    def incomplete(self) -> list[tuple[str, str, int]]:
        """The runs without summary.json in their folder (to train or to resume)."""
        return [run for run in self.runs() if not records.is_complete(self.run_folder(run))]

    def run_folder(self, run: tuple[str, str, int]) -> Path:
        return records.run_folder(self.runs_dir, *run)


def make_plan(
    args: argparse.Namespace,
    config_dir: Path = paths.CONFIG_DIR,
    default_methods: Sequence[str] | None = None,
) -> Plan:
    """The experiment's grid with --methods/--tasks/--seeds and the grid overrides applied.

    A ``method=``, ``env.task=`` or ``seed=`` override on the command line replaces that axis of
    the experiment's grid, as it would in a plain Hydra multirun. With --no-run, an
    ``--experiment`` without a config names a runs folder (e.g. one copied back from a cluster),
    whose rows and columns are --methods (default `default_methods`, else the paper's Table 1)
    and --tasks (the paper's).
    """
    names = catalog.experiment_names(config_dir)
    if args.experiment in names:
        found = catalog.experiment(args.experiment, config_dir)
        grid = {"method": list(found.methods), "env.task": list(found.tasks)}
        grid["seed"] = [str(s) for s in found.seeds]
        experiment_name, own_budget = found.experiment_name, found.budget
    elif args.no_run:
        paper = catalog.experiment(catalog.PAPER_EXPERIMENT, config_dir)
        grid = {"method": list(default_methods or paper.methods), "env.task": list(paper.tasks)}
        grid["seed"] = ["0"]  # unused: nothing is launched
        experiment_name, own_budget = args.experiment, None
    else:
        raise SystemExit(f"unknown experiment '{args.experiment}'; valid: {', '.join(names)}")
    budget = args.budget or own_budget or "smoke"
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
        grid["seed"] = [str(s) for s in args.seeds]
    elif not seed_override and budget in DEFAULT_SEEDS:
        grid["seed"] = [str(s) for s in DEFAULT_SEEDS[budget]]
    for key in GRID_KEYS:
        if not grid.get(key):
            raise SystemExit(f"experiment {args.experiment}: no values for {key}")
    methods = tuple(grid["method"])
    available = method_configs(config_dir)
    return Plan(
        experiment=args.experiment,
        experiment_name=experiment_name,
        budget=budget,
        methods=methods,
        missing_methods=tuple(m for m in methods if m not in available),
        tasks=tuple(grid["env.task"]),
        seeds=tuple(int(s) for s in grid["seed"]),
        runs_dir=Path(args.runs_root) / experiment_name,
        overrides=tuple(rest),
        loaded_seeds=tuple(int(s) for s in grid["seed"])
        if args.seeds is not None or seed_override
        else None,
    )


def multirun_command(plan: Plan, launcher: str) -> list[str]:
    """The Hydra multirun that trains every run of the plan that has a method config."""
    command = [
        *train_entry(),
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


def local_jobs(plan: Plan, threads: int) -> list[Job]:
    """One job for each incomplete run of the plan, trained in its run folder; logs in
    ``<runs_dir>/logs/<method>_<task>_seed<k>.log`` (as reproduce/study.py's)."""
    settings = [
        f"budget={plan.budget}",
        f"experiment_name={plan.experiment_name}",
        f"torch_threads={threads}",
        *plan.overrides,
    ]
    return [
        Job(
            job_name(run),
            train_command(plan.experiment, run, plan.runs_dir, settings),
            plan.runs_dir / "logs" / f"{job_name(run)}.log",
            done=functools.partial(records.is_complete, plan.run_folder(run)),
            key=run,
        )
        for run in plan.incomplete()
    ]


def train_locally(plan: Plan, jobs: int, threads: int) -> list[str]:
    """Train the plan's incomplete runs, `jobs` at a time; the names of those that failed.
    A stop (SIGTERM) exits 143 once the jobs in progress have checkpointed."""
    prog = Path(sys.argv[0]).name
    env = os.environ | {"OMP_NUM_THREADS": str(threads)}
    schedule = Schedule(local_jobs(plan, threads), prog)
    cause = schedule.run(Pool(prog, jobs, env))
    if cause is not None:
        print(f"{prog}: stopped by {cause}; the same command resumes", file=sys.stderr, flush=True)
        raise SystemExit(records.STOPPED_EXIT)
    return sorted(schedule.failed)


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


def run_sweep(args: argparse.Namespace, plan: Plan) -> list[str]:
    """Train the plan's incomplete runs unless --no-run; the runs that failed (basic launcher).
    A failed multirun stops the script before aggregation."""
    report_plan(plan)
    if args.no_run:
        return []
    if not plan.swept_methods:
        print("nothing to train: no method of the experiment has a config", flush=True)
        return []
    todo = plan.incomplete()
    if not todo:
        print(f"all {len(plan.run_dirs())} runs complete; nothing to train", flush=True)
        return []
    print(f"{len(todo)} of {len(plan.run_dirs())} runs to train or resume", flush=True)
    if args.launcher == "basic":
        return train_locally(plan, args.jobs, args.threads)
    command = multirun_command(plan, args.launcher)
    print("+", " ".join(command), flush=True)
    subprocess.run(command, check=True)
    return []


def load(args: argparse.Namespace, plan: Plan) -> Selection:
    """Export the plan's complete runs and load the compact scores of its tasks and seeds.

    Exits with one line on stderr (status 1) when there is nothing to build from.
    """
    try:
        return artefacts.collect(
            plan.experiment_name,
            args.budget,
            plan.tasks,
            plan.loaded_seeds,
            args.runs_root,
            args.scores_dir,
        )
    except (SelectionError, RecordError) as error:
        fail(error)


def fail(error: Exception) -> None:
    print(f"{Path(sys.argv[0]).name}: {error}", file=sys.stderr, flush=True)
    raise SystemExit(1)


def reference_dir(args: argparse.Namespace) -> Path | None:
    """The paper's numbers folder, or None with --reference none."""
    return None if str(args.reference).lower() == "none" else args.reference


def tables_of(
    args: argparse.Namespace, plan: Plan, chosen: Selection, names: Sequence[str]
) -> list[TableData]:
    """The named tables of the plan's rows (--methods or a method= override replace them)."""
    methods = plan.methods if (args.methods or _overridden(args, "method")) else None
    return artefacts.build_tables(chosen, names, plan.tasks, methods, reference_dir(args))


def _overridden(args: argparse.Namespace, key: str) -> bool:
    return any(o.partition("=")[0] == key for o in args.overrides)


def write_tables(args: argparse.Namespace, plan: Plan, built: Sequence[TableData]) -> list[Path]:
    """Write each table's CSV, LaTeX and Markdown and report its missing cells."""
    budget = built[0].budget if built else plan.budget
    out = args.out or artefacts.out_dir(paths.TABLES_ROOT, plan.experiment_name, budget)
    for data in built:
        if plan.missing_methods:
            data.notes.append(
                "Not trained (no method config in this checkout): "
                + ", ".join(catalog.display_name(m) for m in plan.missing_methods)
                + "."
            )
    try:
        written = artefacts.write_tables(built, out, force=args.force)
    except artefacts.EmptierTable as error:
        fail(error)
    for data in built:
        missing = ", ".join(f"{r}/{c}" for r, c in data.missing) or "none"
        print(f"{data.name}: {data.protocol.text()}; missing cells: {missing}")
    for path in written:
        print(f"wrote {path}")
    return written


def main(
    description: str,
    experiment: str,
    build: Callable,
    argv: list[str] | None,
    default_methods: Sequence[str] | None = None,
) -> list:
    """Parse, plan, sweep, load; then `build(selection, args, plan)` writes the artefact. Runs
    that failed are named at the end (exit status 1), after the artefact of the others."""
    args = parser(description, experiment).parse_args(argv)
    plan = make_plan(args, default_methods=default_methods)
    failed = run_sweep(args, plan)
    try:
        written = build(load(args, plan), args, plan)
    finally:
        if failed:
            print(
                f"{Path(sys.argv[0]).name}: failed runs: {', '.join(failed)}",
                file=sys.stderr,
                flush=True,
            )
    if failed:
        raise SystemExit(1)
    return written
