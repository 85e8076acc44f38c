"""phbench-train: train one agent on one DMC task and write its run records.

    phbench-train method=r2dreamer env.task=walker_walk budget=smoke

Rerunning the same command resumes from `<run dir>/checkpoints/last.ckpt`; a run whose
`summary.json` exists is complete and is not rerun. SIGTERM checkpoints the run at the next
update boundary and exits with status 143 (phbench.loop).
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from pathlib import Path
from typing import Any, Literal, NamedTuple, NoReturn

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco's GL backends

import hydra
import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig, OmegaConf, open_dict

from phbench import cpu_bf16
from phbench import fork as forks
from phbench.agent import NonFiniteLossError
from phbench.compiled import compile_update
from phbench.config_schema import config_problems, problem_line
from phbench.console import quiet_third_party_output
from phbench.data.datamodule import ReplayDataModule, ReplayStream
from phbench.data.replay import Replay
from phbench.envs import VectorEnv
from phbench.envs.dmc import resolve_task
from phbench.loggers import TrainCSVLogger, wandb_logger
from phbench.loop import CheckpointError, FrameLimitReached, LoopSettings, OnlineLoop
from phbench.nets.layers import compile_channel_norms
from phbench.results.lock import RunLocked, describe_holder
from phbench.results.lock import acquire as lock_run_dir
from phbench.results.records import (
    CHECKPOINT_FILE,
    STOPPED_EXIT,
    RecordError,
    config_changes,
    is_complete,
    loop_counters,
    recorded_config,
    set_aside_attempt,
    write_manifest,
    write_run_config,
)
from phbench.results.scores import write_in_run
from phbench.runtime import retain_freed_memory

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


def env_seed(run_seed: int, worker: int, split: Literal["train", "eval"]) -> int:
    """Reproducible per-worker env seeds; eval seeds never coincide with train seeds."""
    return run_seed * 10_000 + (5_000 if split == "eval" else 0) + worker


# Departures of the shared backbone from the reference code and the paper's text, common to
# every method; each method module adds its own in `DEVIATIONS`.
BACKBONE_DEVIATIONS: tuple[str, ...] = (
    "evaluation envs are seeded apart from the training envs (the reference seeds both with "
    "seed + worker): docs/backbone.md §14",
    "one more evaluation after the last update, at exactly the budget: docs/backbone.md §14",
    "replay latents are stored as float16 deter and the class index of each stochastic group: "
    "docs/backbone.md §14",
    "imagination weights w_tau include j = 0 (the R2 code), where the paper writes "
    "prod_{1..t}: docs/backbone.md §14",
)


def run_deviations(cfg: DictConfig) -> list[str]:
    """What a run of `cfg` does differently from the papers and reference code, one line each
    with the document that explains it: the backbone's, the method module's `DEVIATIONS`
    (module of `method._target_`), and a line for any budget other than the paper's."""
    module = importlib.import_module(cfg.method._target_.rpartition(".")[0])
    lines = [*BACKBONE_DEVIATIONS, *getattr(module, "DEVIATIONS", ())]
    if cfg.budget.name != "paper":
        lines.append(
            f"budget={cfg.budget.name} is not the paper's protocol (frames, model size, train "
            "ratio and, at cpu, learning rate and warm-up): docs/protocol.md §1"
        )
    return lines


def config_choices(group: str) -> list[str]:
    return sorted(p.stem for p in (CONFIG_DIR / group).glob("*.yaml"))


def fail(message: str, code: int = 2) -> NoReturn:
    """One line on stderr and exit status `code` (2: bad input, as argparse)."""
    print(f"phbench-train: {message}", file=sys.stderr)
    sys.exit(code)


def check_command_line(args: list[str]) -> None:
    """Fail fast, in one line, on an unknown method, budget, model or task."""
    for arg in args:
        key, _, value = arg.partition("=")
        key = key.lstrip("+~")
        if key in ("method", "budget", "model", "env", "experiment", "logger") and value:
            choices = config_choices(key)
            for item in value.split(","):  # multirun lists
                if item not in choices and not item.startswith(("glob(", "range(")):
                    fail(f"unknown {key} '{item}'; valid choices: {', '.join(choices)}")
        if key == "env.task" and value:
            for item in value.split(","):
                try:
                    resolve_task(item)
                except ValueError as error:
                    fail(str(error))


def check_config_before_start(args: list[str]) -> None:
    """Compose a single run's config as Hydra will and refuse a bad one (`config_schema`)
    before Hydra creates the run dir. Multiruns (sweep overrides, `-m`, an experiment in
    MULTIRUN mode) and command lines Hydra itself rejects are left to Hydra and to the check of
    each job in `train`."""
    from hydra import compose, initialize_config_dir
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.types import RunMode

    if any(arg.startswith("-") for arg in args):
        return
    try:
        if any(o.is_sweep_override() for o in OverridesParser.create().parse_overrides(args)):
            return
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
            cfg = compose("train", overrides=args, return_hydra_config=True)
    except Exception:  # noqa: BLE001 - Hydra reports a malformed command line in its own words
        return
    if OmegaConf.select(cfg, "hydra.mode") == RunMode.MULTIRUN:
        return
    with open_dict(cfg):
        cfg.pop("hydra")
    if problems := config_problems(cfg):
        fail(problem_line(problems))


def refuse_bad_config(cfg: DictConfig, run_dir: Path) -> None:
    """Exit 2 naming every bad value (`config_schema`). Hydra has made the run dir of a
    multirun job by now: it is removed again if it holds nothing but Hydra's job log."""
    problems = config_problems(cfg)
    conflict = None if problems else emulated_bf16_conflict(cfg)
    if not problems and conflict is None:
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
    fail(problem_line(problems) if problems else conflict)


def cpu_bf16_kernels(cfg: DictConfig) -> str | None:
    """'native' | 'emulated': the kernels of a CPU bf16-mixed run (`phbench.cpu_bf16`); None for
    any other run."""
    if cfg.precision != "bf16-mixed" or device_of(cfg) != "cpu":
        return None
    return cpu_bf16.resolve(cfg.cpu_bf16)


def emulated_bf16_conflict(cfg: DictConfig) -> str | None:
    """compile=true cannot keep emulated bf16 kernels' rounding (`phbench.cpu_bf16`): Inductor
    fuses the bf16 round trips away. None when the combination does not arise."""
    if not (cfg.compile and cpu_bf16_kernels(cfg) == "emulated"):
        return None
    return (
        "compile=true with emulated CPU bf16 kernels (cpu_bf16): Inductor would fuse away their "
        "bf16 rounding; use compile=false, precision=32, or cpu_bf16=native on a CPU whose "
        "oneDNN has bf16 kernels"
    )


def device_of(cfg: DictConfig) -> str:
    return resolve_device(cfg.device)


def resolve_device(device: str) -> str:
    """The `device` key's value as the device a run uses: "auto" is CUDA where available."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


def train_stream_seed(cfg: DictConfig) -> int:
    """The seed of a run's torch, replay-sampling and training-env streams: the run's seed, or
    a fork's own (`phbench.fork.stream_seed`)."""
    if "fork" not in cfg:
        return int(cfg.seed)
    return forks.stream_seed(cfg.seed, cfg.fork.frames, cfg.fork.seed)


def build_envs(cfg: DictConfig) -> tuple[VectorEnv, VectorEnv]:
    """Training envs seeded from `train_stream_seed`, evaluation envs from the run's seed (a
    fork evaluates from its parent's start states)."""
    train_seed = train_stream_seed(cfg)
    env_kwargs = dict(
        image_size=cfg.env.image_size,
        action_repeat=cfg.env.action_repeat,
        time_limit=cfg.env.time_limit,
        camera=cfg.env.camera,
    )
    train = VectorEnv(
        cfg.env.task,
        [env_seed(train_seed, i, "train") for i in range(cfg.train.env_num)],
        parallel=cfg.train.env_num > 1,
        **env_kwargs,
    )
    evaluation = VectorEnv(
        cfg.env.task,
        [env_seed(cfg.seed, i, "eval") for i in range(cfg.train.eval_env_num)],
        parallel=cfg.train.eval_env_num > 1,
        **env_kwargs,
    )
    return train, evaluation


def trainer_precision(cfg: DictConfig, device: str) -> str:
    """fp16 AMP exists only on CUDA; a CPU run of such a config uses fp32 and says so."""
    if cfg.precision == "16-mixed" and device != "cuda":
        print("phbench-train: precision=16-mixed needs CUDA; using 32 on this CPU")
        return "32"
    return str(cfg.precision)


def machine(device: str) -> str:
    """The machine a run on `device` ("cpu" or "cuda") trains on: the GPU's name, or "cpu
    (<model>)"; what `records.machine_of` reads back from a manifest's device line."""
    if device == "cuda":
        return torch.cuda.get_device_name()
    return f"cpu ({cpu_bf16.cpu_model() or 'unknown model'})"


def describe_device(device: str, bf16_kernels: str | None) -> str:
    """The manifest's device line: the `machine` and, on CPU under bf16-mixed, whether the
    matmuls and convolutions ran on bf16 kernels or on fp32 ones (`phbench.cpu_bf16`)."""
    text = machine(device)
    return text if bf16_kernels is None else f"{text}, {bf16_kernels} bf16 kernels"


def env_spec(env: VectorEnv) -> dict:
    """What a method may need to know about the task besides pixels (e.g. PH-Dreamer's dt)."""
    return dict(
        task=env.task,
        nq=env.nq,
        nv=env.nv,
        nu=env.nu,
        act_dim=env.act_dim,
        control_dt=env.control_dt,
        agent_dt=env.agent_dt,
        action_repeat=env.action_repeat,
    )


def instantiate_agent(
    cfg: DictConfig,
    obs_shape: tuple[int, int, int],
    act_dim: int,
    env_spec: dict | None = None,
    budget_frames: int | None = None,
) -> L.LightningModule:
    """The method's LightningModule (its config node's `_target_`) for the given spaces."""
    scales = OmegaConf.to_container(cfg.loss_scales) | OmegaConf.to_container(
        cfg.method.loss_scales
    )
    return instantiate(
        cfg.method,
        obs_shape=obs_shape,
        act_dim=act_dim,
        model=cfg.model,
        optim=cfg.optim,
        loss_scales=scales,
        kl_free=cfg.kl_free,
        env_spec=env_spec,
        budget_frames=cfg.budget.env_frames if budget_frames is None else budget_frames,
        _recursive_=False,
    )


def build_agent(cfg: DictConfig, env: VectorEnv) -> L.LightningModule:
    """The method's agent for `env`'s observation/action spaces and physics spec."""
    return instantiate_agent(cfg, env.obs_shape, env.act_dim, env_spec(env))


def loggers(cfg: DictConfig, run_dir: Path, train_csv: TrainCSVLogger) -> list:
    """train.csv always (it feeds the records); TensorBoard event files (`<run dir>/tensorboard`)
    or W&B run files (`<run dir>/wandb`) in addition if asked."""
    if cfg.logger.kind == "tensorboard":
        from lightning.pytorch.loggers import TensorBoardLogger

        return [train_csv, TensorBoardLogger(str(run_dir), name="tensorboard", version="")]
    if cfg.logger.kind == "wandb":
        return [train_csv, wandb_logger(run_dir, cfg.logger.project, cfg.logger.mode, cfg.run_name)]
    return [train_csv]


def require_logger_package(cfg: DictConfig) -> None:
    """Exit 2, before anything is written, if the logger's optional package is missing."""
    kind = cfg.logger.kind
    if kind in ("tensorboard", "wandb") and importlib.util.find_spec(kind) is None:
        fail(f"logger={kind} needs the {kind} package: pip install -e '.[{kind}]'")


class Resume(NamedTuple):
    """The checkpoint a run resumes from and its loop counters (`records.loop_counters`)."""

    checkpoint: Path
    counters: dict[str, Any]


def checkpoint_to_resume(run_dir: Path, resume: bool) -> Resume | None:
    """The run's last checkpoint if it should be resumed; exits naming it if it is corrupt."""
    path = run_dir / CHECKPOINT_FILE
    if not (resume and path.exists()):
        return None
    return resume_from(
        path,
        "it was left untouched - move it away, or pass resume=false to start this run over "
        "(the old records then go to discarded/)",
    )


def resume_from(path: Path, advice: str) -> Resume:
    """`path` and its loop counters; exits naming the file and `advice` if it is corrupt (a
    run's own last checkpoint, or the parent's kept pair a fork starts from)."""
    try:
        return Resume(path, loop_counters(path))
    except RecordError as error:
        sys.exit(f"phbench-train: corrupt checkpoint {error}; {advice}")


def check_same_run(run_dir: Path, config: dict) -> None:
    """Refuse to resume (or call complete) a run dir whose records came from another config."""
    try:
        previous = recorded_config(run_dir)
    except RecordError as error:
        sys.exit(f"phbench-train: {error}; move the run dir away to start it over")
    changes = config_changes(previous, config) if previous is not None else []
    if changes:
        shown = "; ".join(changes[:8])
        more = f"; ... ({len(changes)} keys in all)" if len(changes) > 8 else ""
        sys.exit(
            f"phbench-train: {run_dir} holds a run with a different config ({shown}{more}); "
            "use another experiment_name (or hydra.run.dir=) for the new config, or move "
            "the run dir away to start it over"
        )


def train(cfg: DictConfig, run_dir: Path | None = None) -> Path:
    """Train and evaluate one run; return its run dir (Hydra's, unless given: a fork's). The
    config is checked first, and the run dir is locked for this process while it trains
    (`phbench.results.lock`)."""
    quiet_third_party_output()
    if run_dir is None:
        run_dir = Path(HydraConfig.get().runtime.output_dir)
        refuse_bad_config(cfg, run_dir)
    elif problems := config_problems(cfg):
        fail(problem_line(problems))
    elif (conflict := emulated_bf16_conflict(cfg)) is not None:
        fail(conflict)
    require_logger_package(cfg)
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
        return train_locked(cfg, run_dir)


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
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    retain_freed_memory()  # no page faults on every update's large tensors (phbench.runtime)
    L.seed_everything(train_stream_seed(cfg), workers=True, verbose=False)
    torch.use_deterministic_algorithms(cfg.deterministic, warn_only=True)
    device = device_of(cfg)
    if device == "cuda":  # TF32 tensor cores for fp32 matmuls and convolutions, as the reference
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    bf16_kernels = cpu_bf16_kernels(cfg)
    if bf16_kernels is not None:
        cpu_bf16.configure(bf16_kernels)
    checkpoint = resumed.checkpoint if resumed else None
    fork_start = checkpoint is None and "fork" in cfg  # a fork's first start: the parent's pair
    if checkpoint is None and (moved := set_aside_attempt(run_dir)) is not None:
        start = "the parent's pair" if fork_start else "frame 0"
        print(f"phbench-train: starting over from {start}; the earlier records are in {moved}")
    if fork_start:
        checkpoint = forks.start_checkpoint(cfg)
        resumed = resume_from(checkpoint, "the parent's kept pair cannot be forked")
    write_manifest(
        run_dir,
        config,
        cfg.budget.name,
        describe_device(device, bf16_kernels),
        run_deviations(cfg),
    )
    train_env, eval_env = build_envs(cfg)
    try:
        agent = build_agent(cfg, train_env)
        agent.check_finite_every_update = device == "cpu"  # a free check there (agent.py)
        if cfg.compile_norms:
            compile_channel_norms(agent)
        if cfg.compile:
            compile_update(agent, device)
        replay = Replay(train_env.num_envs, cfg.train.replay_capacity, seed=cfg.seed)
        settings = LoopSettings.from_config(cfg)
        settings.keep_frames = tuple(sorted({*settings.keep_frames, *agent.stage_start_frames()}))
        run_info = dict(
            method=cfg.method.name,
            task=cfg.env.task,
            seed=cfg.seed,
            budget=cfg.budget.name,
            experiment=cfg.experiment_name,
        )
        if "fork" in cfg:
            run_info["fork"] = forks.identity(cfg)
        loop = OnlineLoop(
            train_env, eval_env, replay, settings, run_dir, run_info, progress=sys.stderr.isatty()
        )
        if "fork" in cfg:
            agent.fork_stream = train_stream_seed(cfg)
        if fork_start:
            loop.start_fork(checkpoint.parent, train_stream_seed(cfg))
            agent.fork_start = True
        stream = ReplayStream(
            replay,
            cfg.train.batch_size,
            cfg.train.batch_length,
            cfg.model.rssm.classes,
            before_sample=loop.ensure_ready,
        )
        logger = TrainCSVLogger(run_dir)
        if resumed is not None:
            logger.truncate_after(resumed.counters["env_frames"])
        trainer = L.Trainer(
            accelerator="gpu" if device == "cuda" else "cpu",
            devices=1,
            max_epochs=-1,
            max_steps=-1,
            logger=loggers(cfg, run_dir, logger),
            callbacks=[loop],
            enable_checkpointing=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            log_every_n_steps=1,  # unused: the agent's rows go to the loggers directly
            num_sanity_val_steps=0,
            default_root_dir=str(run_dir),
            precision=trainer_precision(cfg, device),
        )
        try:
            trainer.fit(
                agent,
                datamodule=ReplayDataModule(stream, pin_memory=device == "cuda"),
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
        train_env.close()
        eval_env.close()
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
    check_command_line(sys.argv[1:])
    check_config_before_start(sys.argv[1:])
    hydra_main()


if __name__ == "__main__":
    main()
