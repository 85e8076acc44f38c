"""Shared probe trajectories for the log phase volume (Table 2, docs/metrics.md §3).

Per task, the final ``r2dreamer`` seed-0 policy runs a few evaluation-mode episodes once; their
observations and executed actions are stored as a fixture, and every trained model of the task
is then fed the *same* sequences: encoder, then posterior rollout from the zero state. The
first D/4 deter units along that rollout (``deter_phys``; PH-Dreamer adds its projected
``ph_x``) go to the run's ``phase_probes.npz``, which the phase-volume metric reads in place of
the run's own final-evaluation probes.

Files, below the experiment's runs folder:

    probe_trajectories/<task>.npz     image (E, T, C, H, W) uint8, action (E, T, A) float32,
                                      is_first (E, T) bool, qpos (E, T, nq), energy (E, T, 2),
                                      reward (E, T); attrs in ``source`` (the run it came from)
    <method>/<task>/seed<k>/phase_probes.npz
                                      deter_phys (E, T, D/4) float32 [+ ph_x (E, T, N)],
                                      trajectories_sha256 (the fixture it was fed)

Time alignment, as in the run's own probes.npz trace: ``action[:, t]`` is chosen after
observation ``t`` and executed until ``t + 1`` (the last one of an episode is zero). The RSSM
wants the action that *led to* observation ``t``, so the rollout shifts it by one:

    obs       o_0   o_1   o_2  ...  o_T
    action    a_0   a_1   a_2  ...  0        (executed after o_t)
    observe   0     a_0   a_1  ...  a_{T-1}  (led to o_t; zero with is_first at t = 0)
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from phbench.envs import VectorEnv, env_arguments
from phbench.rundir.manifest import fill_added_keys
from phbench.rundir.records import CHECKPOINT_FILE, PHASE_PROBES_FILE, is_complete, run_folder

TRAJECTORIES_DIR = "probe_trajectories"
SOURCE_METHOD = "r2dreamer"  # docs/metrics.md §3: the final R2-Dreamer seed-0 policy drives them
SOURCE_SEED = 0
EPISODES = 10
# Outside every run's train/eval env seeds (build.env_seed: run_seed * 10_000 + ...), so the
# probe episodes are starts no run was trained or evaluated on.
PROBE_ENV_SEED = 1_000_000_007
PHASE_KEYS = ("deter_phys", "ph_x")


@dataclass
class LoadedRun:
    """A trained agent rebuilt from its run folder, with an env of its task."""

    agent: torch.nn.Module
    cfg: DictConfig
    env: VectorEnv


def run_config(run_dir: Path) -> DictConfig:
    """The config the run trained with (Hydra's ``.hydra/config.yaml``), with the keys added
    since it was recorded at the values that reproduce it (`fill_added_keys`)."""
    path = run_dir / ".hydra" / "config.yaml"
    if not path.exists():
        raise FileNotFoundError(f"{path}: not a run folder written by phbench-train")
    return fill_added_keys(OmegaConf.load(path))


def probe_env(cfg: DictConfig, seed: int = PROBE_ENV_SEED) -> VectorEnv:
    """One in-process env of the run's task and env settings (image size, repeat, time limit,
    camera, rendering)."""
    return VectorEnv(cfg.env.task, [seed], parallel=False, **env_arguments(cfg.env))


def load_run(
    run_dir: Path | str, device: str = "cpu", checkpoint: Path | str | None = None
) -> LoadedRun:
    """Rebuild a run's agent (phbench.build.build_agent) and load its checkpoints/last.ckpt, or
    `checkpoint` (e.g. a kept pair's state.ckpt)."""
    from phbench.build import build_agent  # torch and Lightning: imported only when needed

    run_dir = Path(run_dir)
    cfg = run_config(run_dir)
    checkpoint = run_dir / CHECKPOINT_FILE if checkpoint is None else Path(checkpoint)
    if not checkpoint.exists():
        raise FileNotFoundError(f"{checkpoint}: the run has no checkpoint")
    env = probe_env(cfg)
    try:
        agent = build_agent(cfg, env)
        state = torch.load(checkpoint, map_location="cpu", weights_only=False)
        agent.load_state_dict(state["state_dict"])
    except Exception:
        env.close()
        raise
    agent.to(device).eval()
    return LoadedRun(agent, cfg, env)


@torch.no_grad()
def collect_trajectories(
    loaded: LoadedRun,
    episodes: int = EPISODES,
    max_steps: int | None = None,
    explore: bool = False,
) -> dict[str, np.ndarray]:
    """Episodes of a loaded policy: observations and executed actions.

    Args:
        loaded: The policy and its env.
        episodes: E, episodes to record.
        max_steps: If set, cut every episode after this many agent steps (smoke budgets).
        explore: Act with the policy's samples instead of its mean (evaluation's way).

    Shapes:
        -> image (E, T, C, H, W) uint8, action (E, T, A) float32, is_first (E, T) bool,
        qpos (E, T, nq), energy (E, T, 2), reward (E, T); T = agent steps + 1 observations.
    """
    keys = ("image", "is_first", "qpos", "energy", "reward")
    out: dict[str, list[np.ndarray]] = {k: [] for k in (*keys, "action")}
    for _ in range(episodes):
        obs = loaded.env.reset()
        state = None
        trace: dict[str, list[np.ndarray]] = {k: [] for k in (*keys, "action")}
        steps = 0
        while True:
            for key in keys:
                trace[key].append(np.asarray(obs[key][0]))
            if bool(obs["is_last"][0]) or (max_steps is not None and steps >= max_steps):
                trace["action"].append(np.zeros(loaded.env.act_dim, dtype=np.float32))
                break
            action, state = loaded.agent.act(obs, state, explore=explore)
            trace["action"].append(np.asarray(action[0], dtype=np.float32))
            obs = loaded.env.step(action)
            steps += 1
        for key, values in trace.items():
            out[key].append(np.stack(values))
    lengths = {len(episode) for episode in out["image"]}
    if len(lengths) != 1:
        # DMC episodes have a fixed length; a ragged set would need padding the metric ignores.
        raise ValueError(f"probe episodes of unequal lengths {sorted(lengths)}")
    arrays = {key: np.stack(values) for key, values in out.items()}
    arrays["is_first"] = arrays["is_first"].astype(bool)
    return arrays


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write atomically, so a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as handle:
        np.savez_compressed(handle, **arrays)
    os.replace(tmp, path)


@torch.no_grad()
def phase_probes(
    agent: torch.nn.Module, trajectories: dict[str, np.ndarray], seed: int = 0
) -> dict[str, np.ndarray]:
    """Feed a trained model the shared episodes; return its phase-space states.

    Encoder, then ``dynamics.observe`` from the zero state (is_first at t = 0), all episodes as
    one batch; stochastic posterior samples are drawn with a fixed torch seed so a rerun gives
    the same states.

    Shapes:
        trajectories image (E, T, C, H, W), action (E, T, A), is_first (E, T) ->
        deter_phys (E, T, D/4) [+ ph_x (E, T, N) for models that project to a PH phase space].
    """
    device = next(agent.parameters()).device
    image = torch.as_tensor(trajectories["image"], device=device)  # (E, T, C, H, W)
    executed = torch.as_tensor(trajectories["action"], device=device, dtype=torch.float32)
    is_first = torch.as_tensor(trajectories["is_first"], device=device).bool()  # (E, T)
    E, T = is_first.shape
    assert image.shape[:2] == (E, T) and executed.shape[:2] == (E, T), (image.shape, executed.shape)
    assert bool(is_first[:, 0].all()), "every probe episode must start with is_first"
    previous = torch.cat([torch.zeros_like(executed[:, :1]), executed[:, :-1]], 1)  # led to o_t
    generator_state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    try:
        embed = agent.encoder(image)  # (E, T, E_dim)
        post, _ = agent.dynamics.observe(
            embed, previous, is_first, agent.dynamics.initial(E, device)
        )
    finally:
        torch.random.set_rng_state(generator_state)
    deter = post.deter.float()  # (E, T, D)
    out = {"deter_phys": deter[..., : deter.shape[-1] // 4].cpu().numpy()}
    # Method-specific phase spaces come from the hook the final evaluation also uses; only the
    # per-step latents are kept (its energy arrays belong to Figure 3, not to Table 2).
    for episode in range(E):
        trace = {
            key: trajectories[key][episode] for key in ("qpos", "energy", "action", "is_first")
        }
        extra = agent.evaluation_probes(trace, deter[episode].cpu().numpy())
        for key in PHASE_KEYS[1:]:
            if key in extra:
                out.setdefault(key, []).append(np.asarray(extra[key], dtype=np.float32))
    return {k: np.stack(v) if isinstance(v, list) else v for k, v in out.items()}


def trajectories_path(runs_dir: Path, task: str) -> Path:
    return Path(runs_dir) / TRAJECTORIES_DIR / f"{task}.npz"


def _newer(path: Path, *than: Path) -> bool:
    return path.exists() and all(path.stat().st_mtime >= p.stat().st_mtime for p in than)


def build_trajectories(
    runs_dir: Path | str,
    task: str,
    episodes: int = EPISODES,
    max_steps: int | None = None,
    force: bool = False,
    device: str = "cpu",
) -> Path | None:
    """Record the shared episodes of one task from the R2-Dreamer seed-0 run, if it is complete.

    Kept if already newer than that run's checkpoint (unless `force`). Returns the fixture's
    path, or None when the source run is missing or incomplete.
    """
    source = run_folder(runs_dir, SOURCE_METHOD, task, SOURCE_SEED)
    if not is_complete(source):
        return None
    path = trajectories_path(Path(runs_dir), task)
    if not force and _newer(path, source / CHECKPOINT_FILE):
        return path
    loaded = load_run(source, device)
    try:
        arrays = collect_trajectories(loaded, episodes, max_steps)
    finally:
        loaded.env.close()
    arrays["source"] = np.array(str(source.relative_to(runs_dir)))
    _save_npz(path, arrays)
    return path


def probe_run(
    run_dir: Path | str, trajectories: Path, force: bool = False, device: str = "cpu"
) -> Path | None:
    """Write one complete run's phase_probes.npz from the task's shared trajectories.

    Kept if already newer than both the run's checkpoint and the trajectories (unless
    `force`). Returns the path, or None for an incomplete run.
    """
    run_dir = Path(run_dir)
    if not is_complete(run_dir):
        return None
    path = run_dir / PHASE_PROBES_FILE
    if not force and _newer(path, run_dir / CHECKPOINT_FILE, trajectories):
        return path
    with np.load(trajectories) as stored:
        arrays = {key: stored[key] for key in stored.files}
    loaded = load_run(run_dir, device)
    try:
        out = phase_probes(loaded.agent, arrays)
    finally:
        loaded.env.close()
    out["trajectories_sha256"] = np.array(file_sha256(trajectories))
    out["is_first"] = arrays["is_first"]
    _save_npz(path, out)
    return path
