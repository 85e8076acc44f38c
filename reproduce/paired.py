"""The paired stage-2 experiment (configs/experiment/stage2_paired.yaml): train, fork, evaluate,
report.

    python reproduce/paired.py                      # everything missing, 2 jobs of 1 thread
    python reproduce/paired.py --parents 0-1        # only these parents and what hangs on them
    python reproduce/paired.py --status             # what is done, what is left, runs' states
    python reproduce/paired.py --report             # tables and figures from the scores only

Jobs, each a subprocess, `--jobs` at a time (`_jobs.Schedule`), in this order of preference (a job
starts once what it needs is done, so a parent's forks and evaluations go before the next
parent's training):

    parent p         phbench-train experiment=stage2_paired seed=p (ends at its kept pair)
    gradient p       reproduce/action_gradient.py on the parent's pair
    evaluate p       reproduce/paired_eval.py on the parent's pair
    fork p arm k     phbench-train fork.parent=... fork.frames=N fork.seed=k fork.arm=arm ...
    evaluate fork    reproduce/paired_eval.py on the fork's final checkpoint

A job is done when its output exists, so the same command resumes (an interrupted training job
resumes from its checkpoint); SIGTERM is passed on to the jobs in progress, no other starts, and
the script exits 143.

A parent and what hangs on it form a family, bound to the parent's kept pair (`Family`): runs
live on one machine, the committed records outlive it. A family whose committed records are
complete is done wherever the queue runs. An incomplete family whose parent is gone is trained
again by the same command; on the same CPU type that gives the same pair and only the missing
jobs run, on another its committed records descend from a different pair, so they are retired
(removed from the scores folder, kept in git's history) and the whole family is redone.

As each job ends, its compact records go to ``results/scores/<experiment>/<budget>/``
(parents/, forks/, paired_eval/, action_gradient/), the files to commit; the tables and figures
are rebuilt from those alone (`phbench.report.paired`), so `--report` on a fresh clone gives the
same files.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from _family import Family, export_records
from _jobs import Job, Pool, Schedule

from phbench.paths import FIGURES_ROOT, RUNS_ROOT, SCORES_ROOT, TABLES_ROOT
from phbench.report import catalog, paired
from phbench.rundir import records, scores, state
from phbench.seeds import seeds_argument

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Layout:
    """Where the experiment's runs and compact records live."""

    experiment: catalog.Experiment
    runs_root: Path
    scores_root: Path

    @property
    def plan(self) -> dict:
        return self.experiment.paired

    @property
    def frames(self) -> int:
        return int(self.plan["frames"])

    @property
    def runs(self) -> Path:
        return self.runs_root / self.experiment.experiment_name

    @property
    def logs(self) -> Path:
        return self.runs / "logs"

    @property
    def scores(self) -> Path:
        return scores.budget_folder(
            self.scores_root, self.experiment.experiment_name, self.experiment.budget or "cpu"
        )

    def parent(self, seed: int) -> Path:
        (method,), (task,) = self.experiment.methods, self.experiment.tasks
        return records.run_folder(self.runs, method, task, seed)

    def fork(self, seed: int, arm: str, fork_seed: int) -> Path:
        (method,), (task,) = self.experiment.methods, self.experiment.tasks
        return (
            self.runs
            / "forks"
            / method
            / task
            / f"seed{seed}"
            / f"frames{self.frames}"
            / arm
            / f"fork_seed{fork_seed}"
        )

    def evaluation(self, seed: int, arm: str, fork_seed: int | None = None) -> Path:
        return paired.evaluation_path(self.scores / "paired_eval", seed, arm, fork_seed)

    def gradient(self, seed: int) -> Path:
        return self.scores / "action_gradient" / f"seed{seed}.csv"


def python(script: str, *args: object) -> list[str]:
    return [sys.executable, str(REPO / "reproduce" / script), *map(str, args)]


def jobs(layout: Layout, parents: list[int], episodes: int, threads: int) -> list[Job]:
    plan, n = layout.plan, layout.frames
    train = [sys.executable, "-m", "phbench.train"]
    out: list[Job] = []

    def job(name, command, done, needs=(), export=lambda: None, run_dir=None) -> Job:
        log = layout.logs / f"{name.replace(' ', '_')}.log"
        return Job(name, command, log, list(needs), done, export, key=run_dir)

    def evaluate(run_dir: Path, target: Path, *kept: object) -> list[str]:
        """reproduce/paired_eval.py on a run (its kept pair with `--kept N`) into `target`."""
        return python(
            "paired_eval.py",
            run_dir,
            *kept,
            "--episodes",
            episodes,
            "--out",
            target,
            "--threads",
            threads,
        )

    for p in parents:
        family = Family(layout, p)
        parent_dir = layout.parent(p)
        parent_name = f"parent {p}"
        out.append(
            job(
                parent_name,
                [
                    *train,
                    f"experiment={layout.experiment.name}",
                    f"seed={p}",
                    f"torch_threads={threads}",
                    f"hydra.sweep.dir={layout.runs.resolve()}",
                ],
                lambda f=family: f.here() or f.complete(),
                export=family.export_parent,
                run_dir=parent_dir,
            )
        )
        gradient = layout.gradient(p)
        out.append(
            job(
                f"gradient {p}",
                python(
                    "action_gradient.py",
                    parent_dir,
                    "--kept",
                    n,
                    "--out",
                    gradient,
                    "--threads",
                    threads,
                ),
                family.output_done(gradient),
                [parent_name],
            )
        )
        target = layout.evaluation(p, paired.PARENT_ARM)
        out.append(
            job(
                f"evaluate parent {p}",
                evaluate(parent_dir, target, "--kept", n),
                family.output_done(target),
                [parent_name],
            )
        )
        for arm, k in family.forks():
            run_dir = layout.fork(p, arm, k)
            fork_name = f"fork {p} {arm} {k}"
            target = layout.evaluation(p, arm, k)
            committed = family.fork_scores(arm, k)

            def fork_ok(run_dir=run_dir, committed=committed, target=target) -> bool:
                # trained here, or trained and evaluated before (its run is not needed again)
                return records.is_complete(run_dir) or (
                    records.is_complete(committed) and target.exists()
                )

            out.append(
                job(
                    fork_name,
                    [
                        *train,
                        f"fork.parent={parent_dir}",
                        f"fork.frames={n}",
                        f"fork.seed={k}",
                        f"fork.arm={arm}",
                        *plan["arms"][arm]["overrides"],
                        f"torch_threads={threads}",
                        f"hydra.run.dir={run_dir}",
                    ],
                    lambda f=family, ok=fork_ok: f.done(ok),
                    [parent_name],
                    export=lambda d=run_dir, folder=committed: export_records(d, folder),
                    run_dir=run_dir,
                )
            )
            out.append(
                job(
                    f"evaluate {p} {arm} {k}",
                    evaluate(run_dir, target),
                    family.output_done(target),
                    [fork_name],
                )
            )
    return out


def run_jobs(queue: list[Job], slots: int, report) -> int:
    """Run the queue, `slots` at a time (`_jobs.Schedule`); the number of failed jobs, or exit 143
    when SIGTERM stopped it (the jobs in progress checkpoint; the same command resumes)."""
    schedule = Schedule(queue, "paired.py", after_done=report)
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    cause = schedule.run(Pool("paired.py", slots, env=env, cwd=REPO))
    if cause is not None:
        print(f"paired.py: stopped by {cause}; the same command resumes", file=sys.stderr)
        raise SystemExit(records.STOPPED_EXIT)
    return len(schedule.failed)


def status_text(queue: list[Job], families: list[Family] = ()) -> str:
    """One line a job: done or todo, and a training job's run state (`phbench.rundir.state`);
    then a line on each parent here that its committed records do not descend from."""
    lines = []
    for job in queue:
        line = f"{'done' if job.done() else 'todo'}  {job.name}"
        if job.key is not None:  # a training job: its run folder
            line += f"  ({state.of_run(job.key, counters=False).text()})"
        lines.append(line)
    lines += [note for family in families if (note := family.note())]
    return "\n".join(lines)


def write_report(layout: Layout, tables_root: Path, figures_root: Path) -> list[Path]:
    """Tables and figures from the compact records; [] while no run has both arms evaluated."""
    from phbench.report import paired_report

    return paired_report.write(
        layout.scores, layout.plan, tables_root, figures_root, layout.experiment
    )


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", default="stage2_paired")
    p.add_argument(
        "--parents",
        type=seeds_argument,
        help="parent seeds, e.g. 0,1 or 0-2 (default: the experiment's)",
    )
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--status", action="store_true", help="print what is done and left")
    p.add_argument("--report", action="store_true", help="only tables and figures from scores")
    p.add_argument("--runs-root", type=Path, default=RUNS_ROOT)
    p.add_argument("--scores-dir", type=Path, default=SCORES_ROOT)
    p.add_argument("--tables-dir", type=Path, default=TABLES_ROOT)
    p.add_argument("--figures-dir", type=Path, default=FIGURES_ROOT)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        experiment = catalog.experiment(args.experiment)
    except ValueError as error:
        raise SystemExit(f"paired.py: {error}") from None
    if not experiment.paired:
        raise SystemExit(f"paired.py: experiment {args.experiment} has no paired plan")
    layout = Layout(experiment, args.runs_root, args.scores_dir)

    def report() -> list[Path]:
        written = write_report(layout, args.tables_dir, args.figures_dir)
        for path in written:
            print(f"wrote {path}")
        return written

    if args.report:
        if not report():
            raise SystemExit(
                f"paired.py: no paired evaluations in {layout.scores}: nothing written"
            )
        return 0
    parents = list(args.parents or experiment.seeds)
    unknown = sorted(set(parents) - set(experiment.seeds))
    if unknown:
        raise SystemExit(
            f"paired.py: parents {unknown} not in {experiment.name}: {list(experiment.seeds)}"
        )
    queue = jobs(layout, parents, int(experiment.paired["eval_episodes"]), args.threads)
    if args.status:
        print(status_text(queue, [Family(layout, p) for p in parents]))
        return 0
    return 1 if run_jobs(queue, args.jobs, report) else 0


if __name__ == "__main__":
    sys.exit(main())
