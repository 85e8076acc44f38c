"""Test helpers: compose the real configs, build agents, make replay-shaped batches."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import collections
from pathlib import Path

import lightning as L
import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from phbench.batch import Batch, random_batch  # noqa: F401 - re-exported for the tests
from phbench.build import build_agent, instantiate_agent
from phbench.envs.vector import _SPEC_KEYS
from phbench.paths import CONFIG_DIR, config_choices

REPO = Path(__file__).resolve().parents[1]
METHODS = config_choices("method")


def compose_config(*overrides: str) -> DictConfig:
    """The train config as `phbench-train <overrides>` would see it (no run dir)."""
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose("train", overrides=list(overrides))


class EnvInfo:
    """The few VectorEnv attributes build_agent reads, taken from a real (unrendered) DMCEnv."""

    def __init__(self, task: str = "walker_walk") -> None:
        from phbench.envs.dmc import DMCEnv

        env = DMCEnv(task, seed=0)
        for key in _SPEC_KEYS:  # the attributes VectorEnv mirrors from its envs
            setattr(self, key, getattr(env, key))
        self.physics = env.physics
        self.num_envs = 1


def make_agent(method: str, env: EnvInfo, *overrides: str, seed: int = 0) -> L.LightningModule:
    cfg = compose_config(f"method={method}", "model=tiny", *overrides)
    L.seed_everything(seed, verbose=False)
    return build_agent(cfg, env)


def fit_on_batch(agent, batch: Batch, steps: int = 1, callbacks=(), precision: str = "32"):
    """Train `steps` updates on the same batch through a real Trainer; return the Trainer."""
    trainer = L.Trainer(
        max_steps=steps,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        num_sanity_val_steps=0,
        precision=precision,
        callbacks=list(callbacks),
    )
    loader = torch.utils.data.DataLoader([batch] * steps, batch_size=None)
    trainer.fit(agent, train_dataloaders=loader)
    return trainer


def run_updates(agent, batch: Batch, steps: int = 1) -> dict[str, float]:
    """Train `steps` updates on the same batch; return the logged metrics."""
    fit_on_batch(agent, batch, steps)
    return agent.train_metrics.flush()  # means over the updates (the values, for one)


def act_obs(env: EnvInfo, n: int = 3, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "image": rng.integers(0, 256, (n, *env.obs_shape), dtype=np.uint8),
        "is_first": np.ones(n, dtype=bool),
    }


class BareOptimizer:
    """What a Trainer's LightningOptimizer does in manual optimisation, without a Trainer:
    `step()` calls the module's `on_before_optimizer_step` (adjust_gradients, AGC), then steps."""

    def __init__(self, agent) -> None:
        self.agent, self.optimizer = agent, agent.configure_optimizers()

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.optimizer.zero_grad(set_to_none=set_to_none)

    def step(self) -> None:
        self.agent.on_before_optimizer_step(self.optimizer)
        self.optimizer.step()


def without_trainer(agent):
    """Let `agent.training_step` run outside a Trainer (unit tests that call it directly)."""
    optimizer = BareOptimizer(agent)
    agent.optimizers = lambda use_pl_optimizer=True: optimizer
    agent.manual_backward = lambda loss: loss.backward()
    return agent


def standalone_agent(method: str, act_dim: int = 6, **kwargs):
    """A tiny agent of `method` built from its config without an env, ready for direct
    `training_step` calls (the baselines' unit tests); kwargs go to `instantiate_agent`."""
    cfg = compose_config(f"method={method}", "model=tiny")
    kwargs.setdefault("budget_frames", 0)
    torch.manual_seed(0)
    return without_trainer(instantiate_agent(cfg, (3, 64, 64), act_dim, **kwargs))


def sequence_batch(
    agent, B: int = 4, T: int = 16, A: int = 6, image: torch.Tensor | None = None
) -> Batch:
    """Random batch with episode starts at t=0 and inside sequence 1 (t=7); no physics arrays."""
    generator = torch.Generator().manual_seed(1)
    is_first = torch.zeros(B, T)
    is_first[:, 0] = 1
    is_first[1, 7] = 1  # an episode boundary inside a window
    if image is None:
        image = torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=generator)
    return Batch(
        image=image,
        action=torch.randn(B, T, A, generator=generator),
        reward=torch.randn(B, T, generator=generator),
        is_first=is_first,
        is_last=torch.zeros(B, T),
        is_terminal=torch.zeros(B, T),
        qpos=torch.zeros(B, T + 1, 1),
        energy=torch.zeros(B, T + 1, 2),
        init=agent.dynamics.initial(B),
        env_index=torch.zeros(B, dtype=torch.long),
        start=torch.zeros(B, dtype=torch.long),
    )


HOST_READS = ("item", "tolist", "__bool__", "__float__", "__int__", "__index__", "cpu", "numpy")


class HostReads:
    """Counts the tensor reads made inside the `with` block, by name."""

    def __enter__(self) -> collections.Counter:
        self.counts: collections.Counter = collections.Counter()
        self.originals = {name: getattr(torch.Tensor, name) for name in HOST_READS}
        for name, original in self.originals.items():
            setattr(torch.Tensor, name, self._counting(name, original))
        return self.counts

    def _counting(self, name, original):
        def counted(tensor, *args, **kwargs):
            self.counts[name] += 1
            return original(tensor, *args, **kwargs)

        return counted

    def __exit__(self, *exc) -> None:
        for name, original in self.originals.items():
            setattr(torch.Tensor, name, original)
