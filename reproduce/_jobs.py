"""The job runner of reproduce/study.py, reproduce/paired.py and the reproduce scripts' local
sweeps (reproduce/_sweep.py): subprocesses, a few at a time, each with its log file, until
nothing is left to start.

`Pool` runs what the caller's `next_job` hands it while a slot is free and reports each exit
to the caller's `ended`. SIGTERM, or the deadline of ``--hours``, is passed on to the jobs in
progress (a training run checkpoints and exits 143, `records.STOPPED_EXIT`) and no job starts
after it; `Pool.stopped` tells such an exit from a failure. `Schedule` is the plain dependency
order of a fixed list of jobs (paired.py's, a local sweep's): a job starts once the jobs it needs
are done, a job done before is not run again, and a job whose need failed is skipped.
`train_command` is the one phbench-train command line of a grid run that study.py and
_sweep.py start.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from phbench.rundir import records


def positive_jobs(text: str) -> int:
    """--jobs: a whole number of at least 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"--jobs must be a positive whole number, got {text!r}")
    return value


def train_entry() -> list[str]:
    """The phbench-train console script beside this Python, else ``python -m phbench.train``."""
    script = Path(sys.executable).with_name("phbench-train")
    # The console script imports phbench.train as a module, so submitit can pickle its task
    # function by reference; `python -m` would make it __main__.
    return [str(script)] if script.exists() else [sys.executable, "-m", "phbench.train"]


def train_command(
    experiment: str, run: tuple[str, str, int], runs_dir: Path, overrides: Sequence[str] = ()
) -> list[str]:
    """phbench-train of one (method, task, seed) run of an experiment's grid, `overrides` after
    the grid keys, in the folder a multirun of the grid gives it: ``<runs_dir>/<method>/<task>/
    seed<k>`` (`records.run_folder`, train.yaml's ``hydra.sweep.dir``/``subdir``)."""
    method, task, seed = run
    runs_dir = Path(runs_dir).resolve()
    return [
        *train_entry(),
        f"experiment={experiment}",
        f"method={method}",
        f"env.task={task}",
        f"seed={seed}",
        *overrides,
        # The experiment configs are multiruns of their grid; this is one run of it.
        "hydra.mode=RUN",
        f"hydra.run.dir={records.run_folder(runs_dir, *run)}",
        # The folder up to which phbench-train removes the empty folders of a refused config.
        f"hydra.sweep.dir={runs_dir}",
    ]


def job_name(run: tuple[str, str, int]) -> str:
    """A grid run's job and log name: ``<method>_<task>_seed<k>``."""
    return f"{run[0]}_{run[1]}_seed{run[2]}"


@dataclass
class Job:
    """One subprocess of a schedule.

    Attributes:
        name: What the messages call it (unique in its schedule).
        command: The argv it runs.
        log: The file its stdout and stderr are appended to.
        needs: Names of the jobs that must be done before it starts.
        done: Whether its output exists (then it is not run, and it counts as done).
        export: Copies its records to where they are committed, once it is done.
        key: The caller's identity of the job (e.g. study.py's (kind, (method, task, seed))).
    """

    name: str
    command: list[str]
    log: Path
    needs: list[str] = field(default_factory=list)
    done: Callable[[], bool] = lambda: False
    export: Callable[[], None] = lambda: None
    key: object = None


def stopped_exit(returncode: int, stopping: bool) -> bool:
    """Whether a job that ended was stopped: while its runner stops, exit 143 (a run
    checkpointed) or death by SIGTERM (signalled before its own handler was installed). A job
    that exits 143 unasked has failed."""
    return stopping and returncode in (records.STOPPED_EXIT, -signal.SIGTERM)


class Pool:
    """Runs jobs as subprocesses, `slots` at a time, in `cwd` with environment `env`.

    Attributes:
        stopping: The cause of the stop once SIGTERM came or the deadline passed (empty before).
    """

    def __init__(
        self,
        prog: str,
        slots: int,
        env: dict[str, str] | None = None,
        cwd: Path | None = None,
        poll_s: float = 2.0,
        deadline: tuple[float, str] | None = None,
    ) -> None:
        """`deadline`: (a `time.monotonic()` time, what the stop message calls it)."""
        self.prog, self.slots, self.env, self.cwd, self.poll_s = prog, slots, env, cwd, poll_s
        self.deadline = deadline
        self.stopping: list[str] = []
        self._running: dict[str, tuple[Job, subprocess.Popen]] = {}

    def stop(self, cause: str) -> None:
        """Start no more jobs and send SIGTERM to those in progress."""
        self.stopping.append(cause)
        for _, process in self._running.values():
            process.send_signal(signal.SIGTERM)

    def stopped(self, returncode: int) -> bool:
        """Whether a job that ended was stopped by this pool (`stopped_exit`)."""
        return stopped_exit(returncode, bool(self.stopping))

    def seconds_left(self) -> float | None:
        return None if self.deadline is None else self.deadline[0] - time.monotonic()

    def run(
        self, next_job: Callable[[], Job | None], ended: Callable[[Job, int], None]
    ) -> str | None:
        """Start `next_job()`'s jobs while a slot is free and it has one, call `ended(job,
        returncode)` as each exits, until none runs and none is handed; the cause of a stop, or
        None. The SIGTERM handler is this pool's only while it runs."""
        previous = signal.signal(signal.SIGTERM, lambda signum, frame: self.stop("SIGTERM"))
        try:
            while True:
                left = self.seconds_left()
                if left is not None and left < 0 and not self.stopping:
                    print(f"{self.prog}: {self.deadline[1]} reached; stopping the jobs", flush=True)
                    self.stop(self.deadline[1])
                while len(self._running) < self.slots and not self.stopping:
                    job = next_job()
                    if job is None:
                        break
                    self._start(job)
                if not self._running:
                    break
                time.sleep(self.poll_s)
                for name, (job, process) in list(self._running.items()):
                    if process.poll() is not None:
                        del self._running[name]
                        ended(job, process.returncode)
        finally:
            signal.signal(signal.SIGTERM, previous)
        return self.stopping[0] if self.stopping else None

    def _start(self, job: Job) -> None:
        job.log.parent.mkdir(parents=True, exist_ok=True)
        with job.log.open("ab") as log:  # the child holds its own copy of the descriptor
            process = subprocess.Popen(
                job.command, cwd=self.cwd, stdout=log, stderr=subprocess.STDOUT, env=self.env
            )
        self._running[job.name] = (job, process)
        if self.stopping:  # SIGTERM came while this job was starting: stop it too
            process.send_signal(signal.SIGTERM)


class Schedule:
    """A fixed list of jobs in their order of preference, each started once what it needs is
    done, unless it is found done by then (`done` is asked again when its turn comes: a job it
    needs may have made or retired its output). `after_done` runs after each job that ends
    done (e.g. to rewrite the tables)."""

    def __init__(
        self, jobs: list[Job], prog: str, after_done: Callable[[], object] = lambda: None
    ) -> None:
        self.prog, self.after_done = prog, after_done
        self.finished = {job.name for job in jobs if job.done()}
        for job in jobs:  # records of jobs done before (e.g. a parent trained by hand)
            if job.name in self.finished:
                job.export()
        self.pending = [job for job in jobs if job.name not in self.finished]
        self.failed: set[str] = set()
        self.stopped: list[str] = []

    def next_job(self) -> Job | None:
        """The first pending job whose needs are done; those whose need failed are skipped."""
        for job in list(self.pending):
            if any(need in self.failed for need in job.needs):
                self.pending.remove(job)
                self.failed.add(job.name)
                print(f"{self.prog}: {job.name}: skipped, a job it needs failed", flush=True)
            elif all(need in self.finished for need in job.needs):
                self.pending.remove(job)
                if job.done():  # its output came in meanwhile, or a job it needs made it valid
                    job.export()
                    self.finished.add(job.name)
                    print(f"{self.prog}: {job.name}: done already", flush=True)
                    continue
                print(f"{self.prog}: {job.name}: started (log {job.log})", flush=True)
                return job
        return None

    def ended(self, pool: Pool, job: Job, returncode: int) -> None:
        if returncode == 0 and job.done():
            job.export()
            self.finished.add(job.name)
            print(f"{self.prog}: {job.name}: done", flush=True)
            self.after_done()
        elif pool.stopped(returncode):
            self.stopped.append(job.name)
            print(f"{self.prog}: {job.name}: stopped; resumes on the next start", flush=True)
        else:
            self.failed.add(job.name)
            print(f"{self.prog}: {job.name}: failed (exit {returncode}; log {job.log})", flush=True)

    def run(self, pool: Pool) -> str | None:
        """Run the schedule on `pool`; the cause of a stop, or None."""
        return pool.run(self.next_job, lambda job, code: self.ended(pool, job, code))
