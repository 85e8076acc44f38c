"""A short real online run in the test process, with every interaction recorded.

`recorded_run` builds the real pieces with phbench-train's functions (`phbench.build`: VectorEnv
on DMC pixels, stepped in this process, the method's agent, OnlineLoop, ReplayStream, a Lightning
Trainer, with a recording Replay) and records, in the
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

from phbench import build
from phbench.data.datamodule import ReplayDataModule
from phbench.data.replay import Replay
from phbench.loop import OnlineLoop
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


def recorded_run(run_dir: Path, *overrides: str, method: str = "r2dreamer") -> dict[str, Any]:
    """Train `method` (model=tiny) for the SMALL_RUN budget plus `overrides`; return the
    recorder, the loop, the agent and the replay after the run."""
    cfg = compose_config(f"method={method}", *SMALL_RUN, *overrides)
    L.seed_everything(cfg.seed, verbose=False)
    recorder = Recorder()
    train_env, eval_env = build.build_envs(cfg, in_process=True)
    try:
        _record_env(train_env, recorder)
        _record_eval_env(eval_env, recorder)
        agent = build.build_agent(cfg, train_env)
        replay = RecordingReplay(train_env.num_envs, cfg.train.replay_capacity, seed=cfg.seed)
        replay.recorder = recorder
        loop = build.build_loop(cfg, agent, (train_env, eval_env), replay, run_dir)
        _record_agent(agent, loop, recorder)
        stream = build.build_stream(cfg, replay, loop)
        trainer = build.build_trainer(cfg, loop, run_dir)
        with torch.random.fork_rng():
            trainer.fit(agent, datamodule=ReplayDataModule(stream))
    finally:
        train_env.close()
        eval_env.close()
    return {"recorder": recorder, "loop": loop, "agent": agent, "replay": replay, "cfg": cfg}
