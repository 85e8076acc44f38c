"""Post-training checks of a complete run, kept beside its committed scores.

A cpu-budget evaluation is 3 episodes, too few to tell a weak policy from an unlucky start, and
its checkpoint lives only on the machine that trained it. `diagnose` measures, from the run's
final checkpoint, what a low or surprising final return needs to be read, and writes it to
``<run>/diagnostics.json`` (exported beside the score by `export.write_run_records`, read by
`reading.read_diagnostics`):

- **policy returns**: `episodes` episodes acting with the policy's mean (as evaluations do) and
  as many with its samples (as training episodes do), from the same initial states in every run
  (`probes.probe_env`'s fixed seed), so runs are compared on the same starts. A mean far below
  the samples says the loss is in evaluation, not in the world model or in training; returns
  that split into high and low episodes say the policy depends on where an episode starts.
- **action effects** (`metrics.action_effects`): does the world model know what actions do?
  Real and model reward sums of constant actions from a few start states of one episode; their
  spread over actions and rank correlation (`action_effects.summarize`); `measure` also returns
  the rows, which `reproduce/diagnose.py --print` shows and diagnostics.json does not keep.

    diagnostics.json  {"format", "summary_sha256" (of the run's summary.json: which run was
                       measured), "checkpoint_frames", "episodes", "policy_mean_returns",
                       "policy_sample_returns", "action_effects": {real_spread, model_spread,
                       spread_ratio, rank_rho}, "action_effects_setup": {horizon, starts}}
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from phbench.metrics.action_effects import action_effects, summarize
from phbench.probes import LoadedRun, collect_trajectories, load_run, probe_env
from phbench.rundir import reading, records

EPISODES = 10  # per way of acting: enough to see a bimodal policy, ~3 min per way at 64x64
STARTS = (10, 30, 50, 70)  # agent steps of the action-effect episode where actions are tried
HORIZON = 15  # agent steps of each action-effect rollout


def episode_returns(loaded: LoadedRun, episodes: int, explore: bool) -> np.ndarray:
    """(episodes,) returns of the loaded policy in its env, acting with samples if `explore`
    (a reset's observation carries reward 0, so an episode's return is its rewards' sum)."""
    rewards = collect_trajectories(loaded, episodes, explore=explore)["reward"]
    return rewards.astype(np.float64).sum(axis=1)


def policy_returns(run_dir: Path | str, episodes: int) -> dict[str, np.ndarray]:
    """{"mean", "sampled"}: (episodes,) returns of the run's final policy acting each way, from
    the same initial states (a fresh probe env of one seed for each way; `torch.manual_seed(0)`
    before each, since the posterior's latent is sampled whichever way the policy acts)."""
    loaded = load_run(run_dir)
    try:
        torch.manual_seed(0)
        mean = episode_returns(loaded, episodes, explore=False)
    finally:
        loaded.env.close()
    loaded.env = probe_env(loaded.cfg)  # the same initial states again
    try:
        torch.manual_seed(0)
        sampled = episode_returns(loaded, episodes, explore=True)
    finally:
        loaded.env.close()
    return {"mean": mean, "sampled": sampled}


def action_effect_rows(
    run_dir: Path | str, horizon: int = HORIZON, starts: Sequence[int] = STARTS
) -> pd.DataFrame:
    """The run's `action_effects` rows (one per start state and constant action; diagnostics.json
    keeps their `summarize`, `reproduce/diagnose.py --print` shows them)."""
    loaded = load_run(run_dir)  # its probe env is in-process, so its physics can be restored
    try:
        torch.manual_seed(0)  # the prior's samples
        return action_effects(loaded.agent, loaded.env.local_env(), starts=starts, horizon=horizon)
    finally:
        loaded.env.close()


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None  # JSON has no NaN


def measure(
    run_dir: Path | str,
    episodes: int = EPISODES,
    horizon: int = HORIZON,
    starts: Sequence[int] = STARTS,
) -> tuple[dict[str, Any], pd.DataFrame]:
    """Measure a run's final checkpoint (module docstring), writing nothing: what
    diagnostics.json holds for it, and the action-effect rows its summary comes from.

    Raises:
        FileNotFoundError: If the folder is no run folder or has no checkpoint.
        ValueError: If `episodes` < 2 (no spread).
    """
    if episodes < 2:
        raise ValueError(f"episodes={episodes}: need at least 2 per way of acting for a spread")
    run_dir = Path(run_dir)
    frames = int(records.loop_counters(run_dir / records.CHECKPOINT_FILE).get("env_frames", 0))
    returns = policy_returns(run_dir, episodes)
    rows = action_effect_rows(run_dir, horizon, starts)
    content = {
        "format": records.DIAGNOSTICS_FORMAT,
        "summary_sha256": reading.summary_sha256(run_dir),  # the run measured
        "checkpoint_frames": frames,
        "episodes": episodes,
        "policy_mean_returns": [round(float(x), 4) for x in returns["mean"]],
        "policy_sample_returns": [round(float(x), 4) for x in returns["sampled"]],
        "action_effects": {k: _finite(v) for k, v in sorted(summarize(rows).items())},
        "action_effects_setup": {"horizon": horizon, "starts": list(starts)},
    }
    return content, rows


def write(run_dir: Path | str, content: dict[str, Any]) -> None:
    """Write `measure`'s content to ``<run>/diagnostics.json`` (atomically)."""
    text = json.dumps(content, indent=1, sort_keys=True) + "\n"
    records.atomic_write_text(Path(run_dir) / records.DIAGNOSTICS_FILE, text)


def diagnose(
    run_dir: Path | str,
    episodes: int = EPISODES,
    horizon: int = HORIZON,
    starts: Sequence[int] = STARTS,
) -> dict[str, Any]:
    """`measure` the run and `write` its diagnostics.json; returns what it wrote (raises as
    `measure`)."""
    content, _ = measure(run_dir, episodes, horizon, starts)
    write(run_dir, content)
    return content
