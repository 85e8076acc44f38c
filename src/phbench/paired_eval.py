"""Paired evaluation: every policy given is run from the same start states with the same noise.

Episode e of every run starts from a fresh env seeded `PAIRED_ENV_SEED + e` (the same physics
start state, checked by the `start_state` digest each row carries) with torch's generator seeded
`PAIRED_TORCH_SEED + e` (the same draws of the posterior's latent samples, the only randomness
of acting with the policy mean). A difference between two runs' episode e is then a difference of
their policies, not of their luck: common random numbers (docs/metrics.md §14).

Every row also names the kept checkpoint pair its policy descends from (`pair`: the digest of
the evaluated pair itself, or of the pair a fork started from), so evaluations of one parent's
arms can be checked to share one parent state.

Per episode: return, the TEC terms and MSJ (phbench.metrics.energy, as in eval.csv), the mean
|a| over steps and action dims, the mean |a_t - a_{t-1}| over consecutive steps, and the fraction
of agent steps with the body upright (`UPRIGHT`, read from MuJoCo after each step; NaN for a
domain without a rule).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from phbench.envs import ENV_ARGUMENTS, VectorEnv
from phbench.fork import pair_digest
from phbench.metrics.energy import EpisodePhysics
from phbench.probes import LoadedRun, load_run, probe_env, run_config
from phbench.rundir.records import CHECKPOINT_FILE

# Outside every run's train/eval seeds (build.env_seed: seed * 10_000 + ...) and the probes'.
PAIRED_ENV_SEED = 2_000_000_000
PAIRED_TORCH_SEED = 7_000
EPISODES = 20

COLUMNS = (
    "episode",
    "env_seed",
    "start_state",
    "pair",
    "return",
    "length",
    "tec_work",
    "tec_heat",
    "msj",
    "mean_abs_action",
    "mean_abs_action_change",
    "upright_fraction",
)


@dataclass(frozen=True)
class UprightRule:
    """A step is upright when `body`'s height is at least `min_height` (m) and its z axis
    points up within `min_zz` (the cosine of its tilt), as dm_control's walker reads them."""

    body: str
    min_height: float
    min_zz: float


# walker: standing height 1.2 m (dm_control's _STAND_HEIGHT); a fallen or kneeling walker's
# torso is below 1 m, a tilt of more than ~26 degrees is not upright.
UPRIGHT: dict[str, UprightRule] = {"walker": UprightRule("torso", 1.0, 0.9)}


class PairedEvalError(ValueError):
    """Runs that cannot be evaluated together; the message names them."""


def check_same_task(run_dirs: Sequence[Path]) -> str:
    """The one task (and env settings) all runs share; PairedEvalError naming them otherwise."""
    keys = ("task", *ENV_ARGUMENTS)
    seen: dict[tuple, list[str]] = {}
    for run_dir in run_dirs:
        env = run_config(Path(run_dir)).env
        seen.setdefault(tuple(env[k] for k in keys), []).append(str(run_dir))
    if len(seen) > 1:
        groups = "; ".join(f"{key[0]} ({len(v)}: {', '.join(v)})" for key, v in seen.items())
        raise PairedEvalError(f"runs of different tasks or env settings cannot be paired: {groups}")
    return next(iter(seen))[0]


def state_digest(env: VectorEnv) -> str:
    """12 hex digits of the physics state (qpos, qvel, act, time): equal start states match."""
    state = env.local_env().physics.get_state()
    return hashlib.sha256(np.ascontiguousarray(state, dtype=np.float64).tobytes()).hexdigest()[:12]


def is_upright(env: VectorEnv, rule: UprightRule | None) -> float:
    if rule is None:
        return float("nan")
    data = env.local_env().physics.named.data
    height = float(data.xpos[rule.body, "z"])
    zz = float(data.xmat[rule.body, "zz"])
    return float(height >= rule.min_height and zz >= rule.min_zz)


def origin_pair(loaded: LoadedRun, checkpoint: Path) -> str:
    """The digest of the kept pair a policy descends from: a fork's start (recorded when it was
    forked), otherwise the evaluated checkpoint itself."""
    fork = loaded.cfg.get("fork")
    if fork:
        return str(fork.get("pair_sha256", "unknown"))
    return pair_digest(checkpoint)


@torch.no_grad()
def episode(loaded: LoadedRun, index: int, pair: str) -> dict[str, float | int | str]:
    """Episode `index` of the paired protocol for one loaded policy (policy mean)."""
    env_seed = PAIRED_ENV_SEED + index
    env = probe_env(loaded.cfg, seed=env_seed)
    try:
        torch.manual_seed(PAIRED_TORCH_SEED + index)
        rule = UPRIGHT.get(str(loaded.cfg.env.task).split("_")[0])
        obs = env.reset()
        start = state_digest(env)
        physics = EpisodePhysics(env.nv)
        physics.add({k: v[0] for k, v in obs.items()})
        state, actions, upright, total = None, [], [], 0.0
        while not obs["is_last"][0]:
            action, state = loaded.agent.act(obs, state, explore=False)
            obs = env.step(action)
            physics.add({k: v[0] for k, v in obs.items()})
            total += float(obs["reward"][0])
            actions.append(np.asarray(action[0], dtype=np.float64))
            upright.append(is_upright(env, rule))
    finally:
        env.close()
    acts = np.stack(actions)  # (T, A)
    changes = np.abs(np.diff(acts, axis=0)).mean() if len(acts) > 1 else float("nan")
    return {
        "episode": index,
        "env_seed": env_seed,
        "start_state": start,
        "pair": pair,
        "return": total,
        "length": len(acts),
        **physics.result(),
        "mean_abs_action": float(np.abs(acts).mean()),
        "mean_abs_action_change": float(changes),
        "upright_fraction": float(np.mean(upright)),
    }


def evaluate(
    run_dir: Path | str, checkpoint: Path | str | None = None, episodes: int = EPISODES
) -> pd.DataFrame:
    """`episodes` paired episodes of one run's policy (its last.ckpt, or `checkpoint`): one row
    each, columns `COLUMNS`."""
    loaded = load_run(run_dir, checkpoint=checkpoint)
    loaded.env.close()  # each episode builds its own env (one seed per episode)
    pair = origin_pair(loaded, Path(checkpoint or Path(run_dir) / CHECKPOINT_FILE))
    rows = [episode(loaded, e, pair) for e in range(episodes)]
    return pd.DataFrame(rows, columns=list(COLUMNS))
