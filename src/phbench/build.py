"""From a composed config to the pieces of a run: envs, agent, replay, loop, replay stream and
Lightning Trainer. `phbench-train` calls `build_run`; probes, the GPU check, the study's machine
line and the tests build what they need with the same functions.

    parts = build_run(cfg, run_dir)             # a run's envs, agent, replay, loop, trainer
    parts.trainer.fit(parts.agent, datamodule=parts.datamodule(), ckpt_path=...)
    parts.close()

A fork (`cfg.fork`, phbench.fork) draws its training streams from its own stream seed and
evaluates from its parent's start states; everything else is built as for any run.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from phbench import cpu_bf16
from phbench import fork as forks
from phbench.compiled import compile_update
from phbench.data.datamodule import ReplayDataModule, ReplayStream
from phbench.data.replay import Replay
from phbench.envs import VectorEnv, env_arguments
from phbench.loggers import TrainCSVLogger, wandb_logger
from phbench.loop import LoopSettings, OnlineLoop
from phbench.nets.layers import compile_channel_norms


def env_seed(run_seed: int, worker: int, split: Literal["train", "eval"]) -> int:
    """Reproducible per-worker env seeds; eval seeds never coincide with train seeds."""
    return run_seed * 10_000 + (5_000 if split == "eval" else 0) + worker


def train_stream_seed(cfg: DictConfig) -> int:
    """The seed of a run's torch, replay-sampling and training-env streams: the run's seed, or
    a fork's own (`phbench.fork.stream_seed`)."""
    if "fork" not in cfg:
        return int(cfg.seed)
    return forks.stream_seed(cfg.seed, cfg.fork.frames, cfg.fork.seed)


# -- device and precision ----------------------------------------------------------------------
def resolve_device(device: str) -> str:
    """The `device` key's value as the device a run uses: "auto" is CUDA where available."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


def device_of(cfg: DictConfig) -> str:
    return resolve_device(cfg.device)


def cpu_bf16_kernels(cfg: DictConfig) -> str | None:
    """'native' | 'emulated': the kernels of a CPU bf16-mixed run (`phbench.cpu_bf16`); None for
    any other run."""
    if cfg.precision != "bf16-mixed" or device_of(cfg) != "cpu":
        return None
    return cpu_bf16.resolve(cfg.cpu_bf16)


def trainer_precision(cfg: DictConfig, device: str) -> str:
    """fp16 AMP exists only on CUDA; a CPU run of such a config uses fp32 and says so."""
    if cfg.precision == "16-mixed" and device != "cuda":
        print("phbench-train: precision=16-mixed needs CUDA; using 32 on this CPU")
        return "32"
    return str(cfg.precision)


def machine(device: str) -> str:
    """The machine a run on `device` ("cpu" or "cuda") trains on: the GPU's name, or "cpu
    (<model>)"; what `manifest.machine_of` reads back from a manifest's device line."""
    if device == "cuda":
        return torch.cuda.get_device_name()
    return f"cpu ({cpu_bf16.cpu_model() or 'unknown model'})"


def describe_device(device: str, bf16_kernels: str | None) -> str:
    """The manifest's device line: the `machine` and, on CPU under bf16-mixed, whether the
    matmuls and convolutions ran on bf16 kernels or on fp32 ones (`phbench.cpu_bf16`)."""
    text = machine(device)
    return text if bf16_kernels is None else f"{text}, {bf16_kernels} bf16 kernels"


def configure_process(cfg: DictConfig) -> str:
    """Threads, seeds, determinism and kernels of this process for a run of `cfg`; returns the
    manifest's device line (`describe_device`)."""
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    L.seed_everything(train_stream_seed(cfg), workers=True, verbose=False)
    torch.use_deterministic_algorithms(cfg.deterministic, warn_only=True)
    device = device_of(cfg)
    if device == "cuda":  # TF32 tensor cores for fp32 matmuls and convolutions, as the reference
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    bf16_kernels = cpu_bf16_kernels(cfg)
    if bf16_kernels is not None:
        cpu_bf16.configure(bf16_kernels)
    return describe_device(device, bf16_kernels)


# -- envs and agent ----------------------------------------------------------------------------
def build_envs(cfg: DictConfig, in_process: bool = False) -> tuple[VectorEnv, VectorEnv]:
    """Training envs seeded from `train_stream_seed`, evaluation envs from the run's seed (a
    fork evaluates from its parent's start states). `in_process`: every env stepped in this
    process (the same results as worker processes, without their start-up)."""
    train_seed = train_stream_seed(cfg)
    env_kwargs = env_arguments(cfg.env)
    train = VectorEnv(
        cfg.env.task,
        [env_seed(train_seed, i, "train") for i in range(cfg.train.env_num)],
        parallel=cfg.train.env_num > 1 and not in_process,
        **env_kwargs,
    )
    evaluation = VectorEnv(
        cfg.env.task,
        [env_seed(cfg.seed, i, "eval") for i in range(cfg.train.eval_env_num)],
        parallel=cfg.train.eval_env_num > 1 and not in_process,
        **env_kwargs,
    )
    return train, evaluation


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
    """The method's agent for `env`'s observation/action spaces and physics spec; a fork's
    agent seeds its own generators from the fork's stream (`local_generator_seed`)."""
    agent = instantiate_agent(cfg, env.obs_shape, env.act_dim, env_spec(env))
    if "fork" in cfg:
        agent.fork_stream = train_stream_seed(cfg)
    return agent


# -- the online loop and its trainer -----------------------------------------------------------
def run_info(cfg: DictConfig) -> dict:
    """What a run's summary.json names it by (and a fork's identity)."""
    info = dict(
        method=cfg.method.name,
        task=cfg.env.task,
        seed=cfg.seed,
        budget=cfg.budget.name,
        experiment=cfg.experiment_name,
    )
    if "fork" in cfg:
        info["fork"] = forks.identity(cfg)
    return info


def build_loop(
    cfg: DictConfig,
    agent: L.LightningModule,
    envs: tuple[VectorEnv, VectorEnv],
    replay: Replay,
    run_dir: Path,
    progress: bool = False,
) -> OnlineLoop:
    """The online loop (collection, evaluation, checkpoints), keeping a checkpoint pair at every
    `keep_checkpoints` frame count and at each of the method's stage starts."""
    settings = LoopSettings.from_config(cfg)
    settings.keep_frames = tuple(sorted({*settings.keep_frames, *agent.stage_start_frames()}))
    return OnlineLoop(*envs, replay, settings, run_dir, run_info(cfg), progress=progress)


def build_stream(cfg: DictConfig, replay: Replay, loop: OnlineLoop) -> ReplayStream:
    """Training batches from `replay`, collected for by `loop` before each sample."""
    return ReplayStream(
        replay,
        cfg.train.batch_size,
        cfg.train.batch_length,
        cfg.model.rssm.classes,
        before_sample=loop.ensure_ready,
    )


def loggers(cfg: DictConfig, run_dir: Path, train_csv: TrainCSVLogger) -> list:
    """train.csv always (it feeds the records); TensorBoard event files (`<run dir>/tensorboard`)
    or W&B run files (`<run dir>/wandb`) in addition if asked."""
    if cfg.logger.kind == "tensorboard":
        from lightning.pytorch.loggers import TensorBoardLogger

        return [train_csv, TensorBoardLogger(str(run_dir), name="tensorboard", version="")]
    if cfg.logger.kind == "wandb":
        return [train_csv, wandb_logger(run_dir, cfg.logger.project, cfg.logger.mode, cfg.run_name)]
    return [train_csv]


def missing_logger_package(cfg: DictConfig) -> str | None:
    """The optional package the configured logger needs and this environment lacks, if any."""
    kind = cfg.logger.kind
    if kind in ("tensorboard", "wandb") and importlib.util.find_spec(kind) is None:
        return kind
    return None


def build_trainer(
    cfg: DictConfig, loop: OnlineLoop, run_dir: Path, logger: list | bool = False
) -> L.Trainer:
    """A Trainer that runs until the loop ends it (the env-frame budget), with no checkpointing
    or logging of its own: the loop checkpoints, the agent's rows go to `logger`."""
    device = device_of(cfg)
    return L.Trainer(
        accelerator="gpu" if device == "cuda" else "cpu",
        devices=1,
        max_epochs=-1,
        max_steps=-1,
        logger=logger,
        callbacks=[loop],
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        log_every_n_steps=1,  # unused: the agent's rows go to the loggers directly
        num_sanity_val_steps=0,
        default_root_dir=str(run_dir),
        precision=trainer_precision(cfg, device),
    )


@dataclass
class RunParts:
    """Everything one run trains with; `close` ends the env workers."""

    cfg: DictConfig
    train_env: VectorEnv
    eval_env: VectorEnv
    agent: L.LightningModule
    replay: Replay
    loop: OnlineLoop
    stream: ReplayStream
    train_csv: TrainCSVLogger
    trainer: L.Trainer

    def datamodule(self) -> ReplayDataModule:
        return ReplayDataModule(self.stream, pin_memory=device_of(self.cfg) == "cuda")

    def close(self) -> None:
        self.train_env.close()
        self.eval_env.close()


def build_run(cfg: DictConfig, run_dir: Path, progress: bool = False) -> RunParts:
    """The envs, agent, replay, loop, stream and trainer of a run of `cfg` in `run_dir` (the
    process configured by `configure_process` first). The envs are closed again if a later
    piece fails to build."""
    train_env, eval_env = build_envs(cfg)
    try:
        agent = build_agent(cfg, train_env)
        agent.check_finite_every_update = device_of(cfg) == "cpu"  # a free check there (agent.py)
        if cfg.compile_norms:
            compile_channel_norms(agent)
        if cfg.compile:
            compile_update(agent, device_of(cfg))
        replay = Replay(train_env.num_envs, cfg.train.replay_capacity, seed=cfg.seed)
        loop = build_loop(cfg, agent, (train_env, eval_env), replay, run_dir, progress)
        stream = build_stream(cfg, replay, loop)
        train_csv = TrainCSVLogger(run_dir)
        trainer = build_trainer(cfg, loop, run_dir, loggers(cfg, run_dir, train_csv))
    except BaseException:
        train_env.close()
        eval_env.close()
        raise
    return RunParts(cfg, train_env, eval_env, agent, replay, loop, stream, train_csv, trainer)
