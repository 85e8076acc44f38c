"""phbench-train: train one agent on one DMC task and write its run records.

    phbench-train method=r2dreamer env.task=walker_walk budget=smoke

Rerunning the same command resumes from `<run dir>/checkpoints/last.ckpt`; a run whose
`summary.json` exists is complete and is not rerun. SIGTERM checkpoints the run at the next
update boundary and exits with status 143 (phbench.loop).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import NoReturn

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco's GL backends

import hydra
from hydra.core.hydra_config import HydraConfig
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig, OmegaConf

from phbench import fork as forks
from phbench import validate
from phbench.agent import NonFiniteLossError
from phbench.build import (
    build_run,
    configure_process,
    train_stream_seed,
)
from phbench.console import quiet_third_party_output
from phbench.deviations import run_deviations
from phbench.loop import CheckpointError, FrameLimitReached
from phbench.paths import CONFIG_DIR
from phbench.resume import Refused, check_same_run, checkpoint_to_resume, resume_from
from phbench.rundir.export import write_in_run
from phbench.rundir.lock import RunLocked, describe_holder
from phbench.rundir.lock import acquire as lock_run_dir
from phbench.rundir.manifest import write_manifest, write_run_config
from phbench.rundir.records import STOPPED_EXIT, RecordError, is_complete, set_aside_attempt
from phbench.runtime import retain_freed_memory


def fail(message: str, code: int = 2) -> NoReturn:
    """One line on stderr and exit status `code` (2: bad input, as argparse)."""
    print(f"phbench-train: {message}", file=sys.stderr)
    sys.exit(code)


def refuse_bad_config(cfg: DictConfig, run_dir: Path) -> None:
    """Exit 2 naming every bad value (`validate.run_problem`). Hydra has made the run dir of a
    multirun job by now: it is removed again if it holds nothing but Hydra's job log."""
    if (problem := validate.run_problem(cfg)) is None:
        return
    hydra_cfg = HydraConfig.get()
    job_log = f"{hydra_cfg.job.name}.log"
    if run_dir.is_dir() and {p.name for p in run_dir.iterdir()} <= {job_log}:
        (run_dir / job_log).unlink(missing_ok=True)
        run_dir.rmdir()
        sweep_dir = Path(hydra_cfg.sweep.dir).resolve()
        folder = run_dir.resolve().parent  # the folders between a job and its sweep dir
        while sweep_dir in folder.parents and not any(folder.iterdir()):
            folder.rmdir()
            folder = folder.parent
    fail(problem)


def train(cfg: DictConfig, run_dir: Path | None = None) -> Path:
    """Train and evaluate one run; return its run dir (Hydra's, unless given: a fork's). The
    config is checked first, and the run dir is locked for this process while it trains
    (`phbench.rundir.lock`)."""
    quiet_third_party_output()
    if run_dir is None:
        run_dir = Path(HydraConfig.get().runtime.output_dir)
        refuse_bad_config(cfg, run_dir)
    elif (problem := validate.run_problem(cfg)) is not None:
        fail(problem)
    if (problem := validate.logger_problem(cfg)) is not None:
        fail(problem)
    try:
        lock = lock_run_dir(run_dir)
    except RunLocked as error:
        fail(str(error), code=1)
    if lock.previous is not None:
        print(
            f"phbench-train: took over the lock of {describe_holder(lock.previous)}, "
            "which is no longer running"
        )
    with lock:
        try:
            return train_locked(cfg, run_dir)
        except Refused as refusal:
            sys.exit(f"phbench-train: {refusal}")


def train_locked(cfg: DictConfig, run_dir: Path) -> Path:
    """`train` once the config is checked and the run dir is this process's."""
    config = OmegaConf.to_container(cfg, resolve=True)
    check_same_run(run_dir, config)
    if is_complete(run_dir):
        print(f"phbench-train: {run_dir} is complete (summary.json exists); nothing to do")
        return run_dir
    resumed = checkpoint_to_resume(run_dir, cfg.resume)
    limit = cfg.get("stop_after_frames")
    if resumed is not None and limit is not None and resumed.counters["env_frames"] >= limit:
        print(
            f"phbench-train: {run_dir} stopped at {resumed.counters['env_frames']} env frames, "
            f"past stop_after_frames={limit}; nothing to do"
        )
        return run_dir
    write_run_config(run_dir, config)  # not for a complete run: it keeps the config it ran with
    retain_freed_memory()  # no page faults on every update's large tensors (phbench.runtime)
    device_line = configure_process(cfg)
    checkpoint = resumed.checkpoint if resumed else None
    fork_start = checkpoint is None and "fork" in cfg  # a fork's first start: the parent's pair
    if checkpoint is None and (moved := set_aside_attempt(run_dir)) is not None:
        start = "the parent's pair" if fork_start else "frame 0"
        print(f"phbench-train: starting over from {start}; the earlier records are in {moved}")
    if fork_start:
        checkpoint = forks.start_checkpoint(cfg)
        resumed = resume_from(checkpoint, "the parent's kept pair cannot be forked")
    write_manifest(run_dir, config, cfg.budget.name, device_line, run_deviations(cfg))
    parts = build_run(cfg, run_dir, progress=sys.stderr.isatty())
    loop, trainer = parts.loop, parts.trainer
    try:
        if fork_start:
            loop.start_fork(checkpoint.parent, train_stream_seed(cfg))
            parts.agent.fork_start = True
        if resumed is not None:
            parts.train_csv.truncate_after(resumed.counters["env_frames"])
        try:
            trainer.fit(
                parts.agent,
                datamodule=parts.datamodule(),
                ckpt_path=checkpoint,
                weights_only=False,  # our own checkpoint: callbacks' and optimizer's state too
            )
        except NonFiniteLossError as error:
            sys.exit(
                f"phbench-train: {error}; the last finite state is in {run_dir / 'checkpoints'}"
            )
        except CheckpointError as error:
            sys.exit(
                f"phbench-train: cannot resume: {error}; pass resume=false to start this run "
                "over (the old records then go to discarded/)"
            )
        except FrameLimitReached as stop:
            print(
                f"phbench-train: {stop}, checkpointed in {run_dir / 'checkpoints'}; run the same "
                "command without stop_after_frames (or with a larger one) to continue"
            )
            return run_dir
        except SIGTERMException:
            # At or after the final update the run is complete: it ends as one (exit 0).
            if not loop.finished:
                fail(
                    f"stopped by SIGTERM at {loop.env_frames} env frames, checkpointed in "
                    f"{run_dir / 'checkpoints'}; run the same command to resume",
                    code=STOPPED_EXIT,
                )
    finally:
        parts.close()
    if is_complete(run_dir):  # compact scores for the tables, once train.csv has its last rows
        try:
            write_in_run(run_dir)
        except (RecordError, ValueError, OSError) as error:  # the run is complete either way
            print(
                f"phbench-train: no compact scores ({error}); make them with reproduce/scores.py",
                file=sys.stderr,
            )
    print(f"phbench-train: records in {run_dir} (eval.csv, train.csv, summary.json)")
    return run_dir


@hydra.main(config_path=str(CONFIG_DIR), config_name="train", version_base="1.3")
def hydra_main(cfg: DictConfig) -> None:
    train(cfg)


def fork_main(args: list[str]) -> None:
    """`phbench-train fork.parent=... fork.frames=... fork.seed=... <overrides>` (phbench.fork)."""
    try:
        cfg, run_dir = forks.fork_config(forks.parse(args))
    except forks.ForkError as error:
        fail(str(error))
    train(cfg, run_dir)


def main() -> None:
    if forks.is_fork_command(sys.argv[1:]):
        fork_main(sys.argv[1:])
        return
    args = sys.argv[1:]
    if problem := validate.command_line_problem(args) or validate.composed_problem(args):
        fail(problem)
    hydra_main()


if __name__ == "__main__":
    main()
