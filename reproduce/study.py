"""Train what is missing of an experiment, a few jobs at a time, then write all its artefacts.

python reproduce/study.py                                 # cpu_study: 2 jobs, 1 thread each
python reproduce/study.py --experiment cpu_study --jobs 2 --threads 1
python reproduce/study.py --no-run                        # only tables and figures
python reproduce/study.py --status                        # each run's state, core-hours left
python reproduce/study.py --hours 2.5                     # stop (checkpointed) after 2.5 h
python reproduce/study.py --hours 2.5 --fit               # start only runs that end within it

Trains the grid's missing runs through the shared job pool (`_jobs`), exports each completed
run's score folder and measures its final checkpoint (reproduce/diagnose.py) as it finishes,
rewrites the tables after each, and writes every artefact at the end; docs/protocol.md §6 says
what SIGTERM, --hours and --fit do.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from _jobs import Job, Pool, job_name, positive_jobs, stopped_exit, train_command

from phbench import paths
from phbench.report import artefacts, catalog, progress
from phbench.report.selection import SelectionError
from phbench.rundir import export, reading, records, scores
from phbench.seeds import seeds_argument

POLL_S = 5.0  # seconds between looks at the jobs
# What --fit allows for a diagnosis (reproduce/diagnose.py): about 6 min of one core at
# budget=cpu (20 episodes of 500 agent steps, 64x64 renders), with a margin.
DIAGNOSE_S = 900.0


def positive_hours(text: str) -> float:
    try:
        hours = float(text)
    except ValueError:
        hours = float("nan")
    if not hours > 0:  # NaN too
        raise argparse.ArgumentTypeError(f"--hours must be a positive number, got {text!r}")
    return hours


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", default="cpu_study", help="configs/experiment/<name>.yaml")
    p.add_argument(
        "--jobs", type=positive_jobs, default=2, help="jobs at once (trainings and diagnoses)"
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads per job")
    p.add_argument("--no-run", action="store_true", help="only write tables and figures")
    p.add_argument(
        "--status",
        action="store_true",
        help="only print each run's state and the core-hours left (phbench.report.progress)",
    )
    p.add_argument("--methods", type=lambda v: v.split(","), help="train only these, e.g. a,b")
    p.add_argument("--seeds", type=seeds_argument, help="train only these, e.g. 1,2 or 0-4")
    p.add_argument(
        "--hours",
        type=positive_hours,
        help="after this many hours stop as on SIGTERM: the runs checkpoint, none starts",
    )
    p.add_argument(
        "--fit",
        action="store_true",
        help="with --hours: start only runs whose training left, at recorded rates, ends in time",
    )
    p.add_argument(
        "--no-diagnose",
        action="store_true",
        help="do not measure complete runs' checkpoints (reproduce/diagnose.py)",
    )
    p.add_argument("--runs-root", type=Path, default=paths.RUNS_ROOT)
    p.add_argument("--scores-dir", type=Path, default=paths.SCORES_ROOT)
    p.add_argument("--tables-dir", type=Path, default=paths.TABLES_ROOT)
    p.add_argument("--figures-dir", type=Path, default=paths.FIGURES_ROOT)
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides for every job")
    return p


def narrowed(
    experiment: catalog.Experiment, methods: list[str] | None, seeds: list[int] | None
) -> list[tuple[str, str, int]]:
    """(method, task, seed) of the grid (`progress.grid`'s order), narrowed by --methods and
    --seeds."""
    return [
        (m, t, s)
        for m, t, s in progress.grid(experiment)
        if (not methods or m in methods) and (seeds is None or s in seeds)
    ]


def todo(
    experiment: catalog.Experiment,
    runs_dir: Path,
    scores_dir: Path | None = None,
    methods: list[str] | None = None,
    seeds: list[int] | None = None,
) -> list[tuple[str, str, int]]:
    """(method, task, seed) of the grid still to train: neither its run folder is complete nor
    its compact scores are committed (a fresh clone has the scores of the runs finished
    elsewhere, not their folders); `methods` and `seeds` narrow the grid.

    Order: runs with a checkpoint first (their training resumes instead of waiting), then
    `progress.grid`'s: task by task in the experiment's order (the first task's table fills
    before a second task starts), each seed by seed in the experiment's method order, so a study
    interrupted at any point has, on each task, a first seed of every method before a third of
    any."""
    grid = narrowed(experiment, methods, seeds)
    scored = (
        scores.budget_folder(scores_dir, experiment.experiment_name, experiment.budget)
        if scores_dir
        else None
    )

    missing = [
        job
        for job in grid
        if not records.is_complete(records.run_folder(runs_dir, *job))
        and not (scored and (records.run_folder(scored, *job) / scores.SCORE_FILE).exists())
    ]
    started = [
        job
        for job in missing
        if (records.run_folder(runs_dir, *job) / records.CHECKPOINT_FILE).exists()
    ]
    return started + [job for job in missing if job not in started]


def estimates(
    args: argparse.Namespace, experiment: catalog.Experiment
) -> dict[tuple[str, str, int], float]:
    """Training seconds each run of the grid still needs (`progress.seconds_left`: its frames left
    at its method's recorded seconds per frame; nan where no run has a rate)."""
    cells = progress.grid_runs(experiment, args.runs_root, args.scores_dir)
    method_rates = progress.rates(cells, this_machine(args))
    return {(c.method, c.task, c.seed): progress.seconds_left(c, method_rates)[0] for c in cells}


def this_machine(args: argparse.Namespace) -> str:
    """The machine this study's runs train on (`phbench.build.machine`), on the device the last
    ``device=`` override names (default ``auto``: the GPU where CUDA is available), whose own
    rates the estimates prefer."""
    from phbench import build  # torch and Lightning: only when estimating

    devices = [o.partition("=")[2] for o in args.overrides if o.startswith("device=")]
    return build.machine(build.resolve_device(devices[-1] if devices else "auto"))


def next_job(queue: list, seconds_left: float | None, needs: dict) -> tuple | None:
    """Take the next job of `queue`: without a deadline (`seconds_left` None) the first; with one
    the longest whose estimated training (`needs`) fits in `seconds_left`, the first of equals.
    Longest first, because a slot that must empty by the deadline does the most training with
    the longest run that ends in it, and shorter runs fill what the others leave (e.g. 2.4 h on
    two slots: two ~2.1 h runs, not a ~2.1 h and a ~1.4 h run with ~1 h idle after it).
    None, and `queue` unchanged, if none fits; a nan estimate never fits."""
    if seconds_left is None:
        return queue.pop(0) if queue else None
    fitting = [i for i, job in enumerate(queue) if needs[job] <= seconds_left]
    if not fitting:
        return None
    return queue.pop(max(fitting, key=lambda i: (needs[queue[i]], -i)))


def undiagnosed(
    experiment: catalog.Experiment,
    runs_dir: Path,
    scores_dir: Path,
    methods: list[str] | None = None,
    seeds: list[int] | None = None,
) -> list[tuple[str, str, int]]:
    """(method, task, seed) of the grid whose run folder here is complete, with the checkpoint
    `reproduce/diagnose.py` measures, and whose score folder has no diagnostics.json of it yet."""
    scored = scores.budget_folder(scores_dir, experiment.experiment_name, experiment.budget)
    return [
        job
        for job in narrowed(experiment, methods, seeds)
        if records.is_complete(run := records.run_folder(runs_dir, *job))
        and (run / records.CHECKPOINT_FILE).exists()
        and reading.read_diagnostics(records.run_folder(scored, *job)) is None
    ]


def diagnose_command(args: argparse.Namespace, experiment: catalog.Experiment, job) -> list[str]:
    run_dir = records.run_folder(args.runs_root / experiment.experiment_name, *job)
    return [
        sys.executable,
        str(Path(__file__).with_name("diagnose.py")),
        str(run_dir),
        f"--scores-dir={args.scores_dir}",
        f"--experiment={experiment.experiment_name}",
    ]


def command(args: argparse.Namespace, experiment: catalog.Experiment, job) -> list[str]:
    """The training of one run of the grid (`_jobs.train_command`), with --threads."""
    runs_dir = args.runs_root / experiment.experiment_name
    return train_command(
        experiment.name, job, runs_dir, [f"torch_threads={args.threads}", *args.overrides]
    )


def log_path(logs: Path, kind: str, job) -> Path:
    """A job's log: ``<method>_<task>_seed<k>.log``, ``..._diagnose.log`` for its diagnosis."""
    return logs / f"{job_name(job)}{'' if kind == 'train' else '_diagnose'}.log"


def train(args: argparse.Namespace, experiment: catalog.Experiment) -> list[str]:
    """Run the missing jobs and the diagnoses, --jobs at a time; returns the jobs that failed."""
    runs_dir = args.runs_root / experiment.experiment_name
    unknown = sorted(set(args.methods or ()) - set(experiment.methods))
    if unknown:
        raise SystemExit(f"study.py: {unknown} not in {experiment.name}: {experiment.methods}")
    if args.fit and args.hours is None:
        raise SystemExit("study.py: --fit needs --hours (the time the runs must end in)")
    queue = todo(experiment, runs_dir, args.scores_dir, args.methods, args.seeds)
    probes = (
        []
        if args.no_diagnose
        else undiagnosed(experiment, runs_dir, args.scores_dir, args.methods, args.seeds)
    )
    try:
        needs = estimates(args, experiment) if args.fit else {}
    except (ValueError, records.RecordError) as error:
        raise SystemExit(f"study.py: --fit: {error}") from None
    # With --fit a run must leave time for its diagnosis too.
    after = 0.0 if args.no_diagnose else DIAGNOSE_S
    total = len(experiment.methods) * len(experiment.tasks) * len(experiment.seeds)
    print(f"{experiment.name}: {len(queue)} of {total} runs to train or resume", flush=True)
    logs = runs_dir / "logs"
    env = os.environ | {"OMP_NUM_THREADS": str(args.threads)}
    deadline = None
    if args.hours is not None:
        deadline = (time.monotonic() + 3600 * args.hours, f"--hours {args.hours:g}")
    pool = Pool("study.py", args.jobs, env, poll_s=POLL_S, deadline=deadline)
    failed = []

    def job(kind: str, grid_job: tuple) -> Job:
        path = log_path(logs, kind, grid_job)
        training = kind == "train"
        need = f", {needs[grid_job] / 3600:.2f} h of training left" if training and needs else ""
        what = job_name(grid_job) if training else f"diagnosing {job_name(grid_job)}"
        print(f"start {what} (log {path}{need})", flush=True)
        maker = command if training else diagnose_command
        return Job(what, maker(args, experiment, grid_job), path, key=(kind, grid_job))

    def next_one() -> Job | None:
        left = pool.seconds_left() if args.fit else None
        # A diagnosis first: a checkpoint is measured while this machine still has it.
        if probes and (left is None or DIAGNOSE_S <= left):
            return job("diagnose", probes.pop(0))
        grid_job = next_job(queue, None if left is None else left - after, needs)
        return None if grid_job is None else job("train", grid_job)

    def finished(done: Job, code: int) -> None:
        kind, grid_job = done.key
        stopping = bool(pool.stopping)
        if kind == "diagnose":
            ok = diagnosed(grid_job, code, stopping, done.log)
        else:
            ok = ended(args, experiment, grid_job, code, stopping)
            if ok and not stopping and not args.no_diagnose:
                probes.append(grid_job)  # ended() while not stopping: the run completed
        if ok and code == 0:  # new scores or diagnostics
            rewrite_artefacts(args, experiment, job_name(grid_job))
        if not ok:
            what = "" if kind == "train" else " (diagnosis)"
            failed.append(f"{records.run_folder(Path(), *grid_job)}{what}")

    stopping = pool.run(next_one, finished)
    if args.fit and queue:
        skipped = ", ".join(f"{job_name(j)} ({progress.hours_text(needs[j])})" for j in queue)
        print(
            f"study.py: --fit: not started, not known to end (with its diagnosis) within "
            f"--hours {args.hours:g} when a job slot was free (hours of training left; ? where "
            f"no run of the method has a rate): {skipped}",
            flush=True,
        )
    if probes:
        print(
            "study.py: not diagnosed (too close to the deadline, or stopped): "
            f"{', '.join(job_name(j) for j in probes)}; measured on the next start while their "
            "run folders are here",
            flush=True,
        )
    if stopping:
        print(f"study.py: stopped by {stopping}; the same command resumes", file=sys.stderr)
        raise SystemExit(records.STOPPED_EXIT)
    return failed


# What writing the tables and figures can raise: nothing to build from, an unreadable record, a
# table that would hold fewer numbers than the one it replaces.
ARTEFACT_ERRORS = (SelectionError, records.RecordError, artefacts.EmptierTable)


def write_artefacts(args: argparse.Namespace, experiment: catalog.Experiment) -> list[Path]:
    """Every table and figure of the study from its scores (`artefacts.report`); the paths."""
    return artefacts.report(
        experiment.experiment_name,
        experiment.budget,
        None,
        args.runs_root,
        args.scores_dir,
        args.tables_dir,
        args.figures_dir,
    )


def rewrite_artefacts(args: argparse.Namespace, experiment: catalog.Experiment, after: str) -> None:
    """Rewrite the tables and figures while the study goes on, once a run's scores or
    diagnostics are written: a study stopped later (a stop exits before the final write) leaves
    tables that match its scores, to be committed with them. A failure is printed, not raised:
    the other jobs go on, and the final write reports it again."""
    try:
        paths = write_artefacts(args, experiment)
    except ARTEFACT_ERRORS as error:
        print(f"study.py: tables not rewritten after {after}: {error}", flush=True)
        return
    print(f"rewrote {len(paths)} tables and figures after {after}", flush=True)


def ended(
    args: argparse.Namespace, experiment: catalog.Experiment, job, returncode: int, stopping: bool
) -> bool:
    """Report a job that ended and write its score folder (`export.export_run`) if it completed;
    False if it failed.

    While the study stops, a run that exits 143 (checkpointed) or dies of SIGTERM (signalled
    before Lightning's handler was installed, i.e. still starting) has not failed: it resumes on
    the next start. A run that exits 143 on its own is a failure: the study would otherwise write
    tables without it and exit 0."""
    run_dir = records.run_folder(args.runs_root / experiment.experiment_name, *job)
    name = str(records.run_folder(Path(), *job))
    if returncode == 0 and records.is_complete(run_dir):
        scored = export.export_run(run_dir, args.scores_dir, experiment.experiment_name)
        print(f"done {name}; scores {scored}", flush=True)
        return True
    if stopped_exit(returncode, stopping):
        print(f"stopped {name}; checkpointed, resumes on the next start", flush=True)
        return True
    print(f"FAILED {name} (exit {returncode})", flush=True)
    return False


def diagnosed(job, returncode: int, stopping: bool, log: Path) -> bool:
    """Report a diagnosis that ended; False if it failed. One stopped by the study wrote
    nothing (diagnostics.json is written at its end, atomically) and runs again on the next start
    while the run folder is here."""
    name = str(records.run_folder(Path(), *job))
    if returncode == 0:
        print(f"diagnosed {name}", flush=True)
        return True
    if stopped_exit(returncode, stopping):
        print(f"stopped diagnosing {name}; measured again on the next start", flush=True)
        return True
    print(f"FAILED diagnosing {name} (exit {returncode}; log {log})", flush=True)
    return False


def main(argv: list[str] | None = None) -> list[Path]:
    return run(parser().parse_args(argv))


def run(args: argparse.Namespace) -> list[Path]:
    """Train (unless --no-run) and write the artefacts; exit 1 naming failed runs at the end."""
    try:
        experiment = catalog.experiment(args.experiment)
    except ValueError as error:
        raise SystemExit(f"study.py: {error}") from None
    if args.status:
        try:
            cells = progress.grid_runs(experiment, args.runs_root, args.scores_dir)
        except (ValueError, records.RecordError) as error:
            raise SystemExit(f"study.py: {error}") from None
        print(progress.status_text(experiment, cells, this_machine(args)))
        return []
    failed = [] if args.no_run else train(args, experiment)
    try:
        paths = write_artefacts(args, experiment)
    except ARTEFACT_ERRORS as error:
        print(f"study.py: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    for path in paths:
        print(f"wrote {path}")
    if failed:
        print(f"study.py: failed runs: {', '.join(failed)}", file=sys.stderr)
        raise SystemExit(1)
    return paths


if __name__ == "__main__":
    main()
