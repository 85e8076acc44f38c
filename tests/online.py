"""A short real online run in the test process, with every interaction recorded.

`recorded_run` wires the real pieces as phbench-train does (VectorEnv on DMC pixels, the
method's agent, Replay, OnlineLoop, ReplayStream, a Lightning Trainer) and records, in the
order they happen: each env reset/step with the action it was given, each replay add, sample
and latent write-back, and each update's batch and output. The recorders call the real methods
and only copy what passes through them, so what the tests check is what the run computed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch

from phbench.data.datamodule import ReplayDataModule, ReplayStream
from phbench.data.replay import Replay
from phbench.envs import VectorEnv
from phbench.loop import LoopSettings, OnlineLoop
from phbench.train import build_agent, env_seed
from tests.helpers import compose_config

# 120 env frames in episodes of 40 (20 agent steps, then a reset step), windows of 8+1 steps,
# one update per 2 agent steps, a 48-step replay (over all streams) that wraps around.
SMALL_RUN = (
    "budget=smoke",
    "env.time_limit=40",
    "budget.env_frames=120",
    "budget.eval_every_frames=1000",
    "budget.checkpoint_every_frames=1000",
    "train.batch_size=2",
    "train.batch_length=8",
    "train.train_ratio=8",
    "train.replay_capacity=48",
)


@dataclass
class Recorder:
    """Everything the run did, in order; `events` names each call."""

    events: list[str] = field(default_factory=list)
    train_obs: list[dict[str, np.ndarray]] = field(default_factory=list)  # reset/step results
    train_actions: list[np.ndarray] = field(default_factory=list)  # given to step, in order
    added: list[dict[str, np.ndarray]] = field(default_factory=list)
    samples: list[dict[str, Any]] = field(default_factory=list)  # window + replay view at sampling
    updates: list[dict[str, Any]] = field(default_factory=list)  # batch, output latent
    written: list[dict[str, np.ndarray]] = field(default_factory=list)
    eval_acts: list[dict[str, np.ndarray]] = field(default_factory=list)  # act(explore=False)
    eval_actions: list[np.ndarray] = field(default_factory=list)  # given to the eval env's step


class RecordingReplay(Replay):
    recorder: Recorder

    def add(self, step):
        self.recorder.events.append("add")
        self.recorder.added.append({k: np.array(v, copy=True) for k, v in step.items()})
        super().add(step)

    def sample(self, batch_size, length):
        window = super().sample(batch_size, length)
        self.recorder.events.append("sample")
        self.recorder.samples.append(
            {"window": {k: v.copy() for k, v in window.items()}, "total": self.total.copy()}
        )
        return window

    def write_latents(self, env_index, positions, latents):
        self.recorder.events.append("write")
        self.recorder.written.append(
            {"env_index": env_index.copy(), "positions": positions.copy()}
            | {k: v.copy() for k, v in latents.items()}
        )
        super().write_latents(env_index, positions, latents)


def _record_env(env, recorder: Recorder) -> None:
    reset, step = env.reset, env.step

    def recorded_reset():
        obs = reset()
        recorder.events.append("reset")
        recorder.train_obs.append({k: np.array(v, copy=True) for k, v in obs.items()})
        return obs

    def recorded_step(action):
        recorder.events.append("env_step")
        recorder.train_actions.append(np.array(action, copy=True))
        obs = step(action)
        recorder.train_obs.append({k: np.array(v, copy=True) for k, v in obs.items()})
        return obs

    env.reset, env.step = recorded_reset, recorded_step


def _record_eval_env(env, recorder: Recorder) -> None:
    step = env.step

    def recorded_step(action):
        recorder.eval_actions.append(np.array(action, copy=True))
        return step(action)

    env.step = recorded_step


def _record_agent(agent, loop: OnlineLoop, recorder: Recorder) -> None:
    training_step, act = agent.training_step, agent.act

    def recorded_training_step(batch, batch_idx):
        recorder.events.append("update")
        output = training_step(batch, batch_idx)
        recorder.updates.append({"batch": batch, "latent": output["latent"]})
        return output

    def recorded_act(obs, state, explore):
        action, new_state = act(obs, state, explore)
        if not explore:  # the policy mean at the posterior act() returned
            with torch.no_grad():
                policy = agent.behavior.policy(agent.dynamics.feat(new_state.latent))
                mean = policy.mean.float().numpy()
            recorder.eval_acts.append({"action": action.copy(), "mean": mean})
        return action, new_state

    agent.training_step, agent.act = recorded_training_step, recorded_act


def in_process_envs(cfg) -> tuple[VectorEnv, VectorEnv]:
    """phbench-train's envs (same tasks, seeds and settings), all stepped in this process: with
    several envs the results are those of the worker processes (test_envs checks parallel ==
    serial) without their start-up cost."""
    kwargs = dict(
        image_size=cfg.env.image_size,
        action_repeat=cfg.env.action_repeat,
        time_limit=cfg.env.time_limit,
        camera=cfg.env.camera,
    )
    envs = []
    for split, count in (("train", cfg.train.env_num), ("eval", cfg.train.eval_env_num)):
        seeds = [env_seed(cfg.seed, i, split) for i in range(count)]
        envs.append(VectorEnv(cfg.env.task, seeds, parallel=False, **kwargs))
    return envs[0], envs[1]


def recorded_run(run_dir: Path, *overrides: str, method: str = "r2dreamer") -> dict[str, Any]:
    """Train `method` (model=tiny) for the SMALL_RUN budget plus `overrides`; return the
    recorder, the loop, the agent and the replay after the run."""
    cfg = compose_config(f"method={method}", *SMALL_RUN, *overrides)
    L.seed_everything(cfg.seed, verbose=False)
    recorder = Recorder()
    train_env, eval_env = in_process_envs(cfg)
    try:
        _record_env(train_env, recorder)
        _record_eval_env(eval_env, recorder)
        agent = build_agent(cfg, train_env)
        replay = RecordingReplay(train_env.num_envs, cfg.train.replay_capacity, seed=cfg.seed)
        replay.recorder = recorder
        settings = LoopSettings.from_config(cfg)
        run_info = dict(method=method, task=cfg.env.task, seed=cfg.seed, budget="smoke")
        loop = OnlineLoop(
            train_env, eval_env, replay, settings, run_dir, run_info | {"experiment": "t"}, False
        )
        _record_agent(agent, loop, recorder)
        stream = ReplayStream(
            replay,
            cfg.train.batch_size,
            cfg.train.batch_length,
            cfg.model.rssm.classes,
            before_sample=loop.ensure_ready,
        )
        trainer = L.Trainer(
            accelerator="cpu",
            devices=1,
            max_epochs=-1,
            max_steps=-1,
            logger=False,
            callbacks=[loop],
            enable_checkpointing=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            num_sanity_val_steps=0,
            default_root_dir=str(run_dir),
        )
        with torch.random.fork_rng():
            trainer.fit(agent, datamodule=ReplayDataModule(stream))
    finally:
        train_env.close()
        eval_env.close()
    return {"recorder": recorder, "loop": loop, "agent": agent, "replay": replay, "cfg": cfg}
