"""Forks: runs that start from another run's kept checkpoint pair (docs/protocol.md §8).

    phbench-train fork.parent=<run dir> fork.frames=<N> fork.seed=<k> [fork.arm=<name>] \\
        method.constraints.dual_lr=0 ...

A fork's config is the parent's resolved config (its `.hydra/config.yaml`) plus the overrides
and a `fork` node naming the parent (folder, config hash, commit) and N. Training starts from the
parent's pair kept at N (`phbench.loop.kept_pair_dir`): weights, optimiser states, buffers,
normalisers, replay contents and the env-frame clock; every random stream after it (torch, replay
sampling, training-env starts) is drawn from `stream_seed`, a function of the parent's seed, N
and `fork.seed`. The evaluation envs keep the parent's seeds, so every fork of one parent is
evaluated from the same start states. Only keys that cannot change the state before N or the
parameter shapes may be overridden (`FORKABLE`): anything else is refused, naming the key.

A fork's identity is (parent, overrides, `fork.seed`); `fork.arm` names its folder,
``<runs root>/<experiment>/forks/<method>/<task>/seed<p>/frames<N>/<arm>/fork_seed<k>``, and a
folder holding another identity is refused like any run dir with another config.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from phbench.config_schema import MAX_SEED
from phbench.loop import KEPT_CHECKPOINT, KEPT_DIR, kept_pair_dir
from phbench.paths import RUNS_ROOT
from phbench.rundir.manifest import RUNTIME_KEYS, config_hash, fill_added_keys
from phbench.rundir.records import HYDRA_CONFIG, MANIFEST_FILE

FORK_KEYS = ("parent", "frames", "seed", "arm")
# Keys a fork may set: what stage 2 does (the constraints, the freeze), how evaluation is run,
# and the runtime keys. None of them is read before the fork point or shapes a parameter.
FORKABLE_PREFIXES = ("method.constraints.",)
FORKABLE_KEYS = (
    "method.freeze_world_model",
    "budget.eval_every_frames",
    "budget.eval_episodes",
    "budget.checkpoint_every_frames",
)


class ForkError(ValueError):
    """A fork command that cannot be run; the message is the one line phbench-train prints."""


def is_fork_command(args: Sequence[str]) -> bool:
    return any(arg.partition("=")[0] in {f"fork.{k}" for k in FORK_KEYS} for arg in args)


def forkable(key: str) -> bool:
    return (
        key.startswith(FORKABLE_PREFIXES)
        or key in FORKABLE_KEYS
        or key.split(".")[0] in RUNTIME_KEYS
    )


@dataclass(frozen=True)
class ForkCommand:
    """A parsed fork command line: the fork keys and the other overrides, in order."""

    parent: Path
    frames: int
    seed: int
    arm: str | None
    overrides: tuple[tuple[str, str], ...]  # (dotted key, value text)
    run_dir: Path | None  # hydra.run.dir= when given


def parse(args: Sequence[str]) -> ForkCommand:
    fork: dict[str, str] = {}
    overrides: list[tuple[str, str]] = []
    run_dir = None
    for arg in args:
        key, sep, value = arg.partition("=")
        if not sep or key.startswith(("+", "~", "-")):
            raise ForkError(f"fork overrides are key=value pairs, got '{arg}'")
        if key.startswith("fork."):
            name = key.removeprefix("fork.")
            if name not in FORK_KEYS:
                raise ForkError(
                    f"unknown fork key '{key}'; valid: fork.{', fork.'.join(FORK_KEYS)}"
                )
            fork[name] = value
        elif key == "hydra.run.dir":
            run_dir = Path(value)
        else:
            overrides.append((key, value))
    missing = [f"fork.{k}" for k in ("parent", "frames", "seed") if k not in fork]
    if missing:
        raise ForkError(
            f"a fork needs {', '.join(missing)} "
            "(fork.parent=<run dir> fork.frames=<N> fork.seed=<k>)"
        )
    for name in ("frames", "seed"):
        if not fork[name].isdigit():
            raise ForkError(f"fork.{name}={fork[name]} (valid: a non-negative integer)")
    seed = int(fork["seed"])
    if seed >= MAX_SEED:
        raise ForkError(f"fork.seed={seed} (valid: an integer in [0, {MAX_SEED - 1}])")
    arm = fork.get("arm")
    if arm is not None and (not arm or "/" in arm or arm.startswith(".")):
        raise ForkError(f"fork.arm={arm} (valid: a folder name without '/')")
    return ForkCommand(
        Path(fork["parent"]), int(fork["frames"]), seed, arm, tuple(overrides), run_dir
    )


def kept_frames(parent: Path) -> list[int]:
    """The env-frame counts at which `parent` kept a checkpoint pair."""
    folder = parent / KEPT_DIR
    if not folder.is_dir():
        return []
    return sorted(
        int(p.name.removeprefix("frames-"))
        for p in folder.glob("frames-*")
        if (p / KEPT_CHECKPOINT).is_file()
    )


def default_arm(overrides: Sequence[tuple[str, str]]) -> str:
    """`arm-<8 hex>` of the sorted overrides that change what is computed."""
    computed = sorted(f"{k}={v}" for k, v in overrides if k.split(".")[0] not in RUNTIME_KEYS)
    return "arm-" + hashlib.sha256("\n".join(computed).encode()).hexdigest()[:8]


def stream_seed(parent_seed: int, frames: int, fork_seed: int) -> int:
    """The seed of every random stream of a fork after its start (torch, replay sampling,
    training envs), in [0, MAX_SEED): one per (parent seed, N, fork seed)."""
    state = np.random.SeedSequence([int(parent_seed), int(frames), int(fork_seed), 0x666F726B])
    return int(state.generate_state(1, dtype=np.uint64)[0] % MAX_SEED)


def _parse_value(text: str) -> Any:
    """An override's value as Hydra reads a plain one (0.1 -> float, true -> bool, null)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    return OverridesParser.create().parse_override(f"v={text}").value()


def fork_config(command: ForkCommand) -> tuple[DictConfig, Path]:
    """The fork's resolved config and run dir; ForkError naming the problem."""
    parent = command.parent
    config_path = parent / HYDRA_CONFIG
    if not config_path.is_file():
        raise ForkError(f"fork.parent={parent} is not a run folder (no {HYDRA_CONFIG})")
    kept = kept_frames(parent)
    if command.frames not in kept:
        listed = ", ".join(map(str, kept)) or "none"
        raise ForkError(
            f"fork.frames={command.frames}: {parent} kept no checkpoint pair there "
            f"(kept at: {listed}); a run keeps pairs at keep_checkpoints and at its method's "
            "stage starts"
        )
    cfg = fill_added_keys(OmegaConf.load(config_path))
    if "fork" in cfg:
        raise ForkError(f"fork.parent={parent} is itself a fork; fork from its parent instead")
    cfg.stop_after_frames = None  # where the parent's process ended is no part of the fork
    cfg.pop("paired", None)  # the experiment's plan, recorded in the parent's config
    for key, value in command.overrides:
        if not forkable(key):
            raise ForkError(
                f"{key} cannot be overridden in a fork: it may change the state before the fork "
                f"or a parameter's shape (valid: {', '.join(p + '*' for p in FORKABLE_PREFIXES)}, "
                f"{', '.join(FORKABLE_KEYS)}, and the runtime keys {', '.join(RUNTIME_KEYS)})"
            )
        if (
            key.split(".")[0] not in RUNTIME_KEYS
            and OmegaConf.select(cfg, key, default="<none>") == "<none>"
        ):
            raise ForkError(f"{key}: the parent's config has no such key")
        OmegaConf.update(cfg, key, _parse_value(value), merge=False, force_add=True)
    arm = command.arm or default_arm(command.overrides)
    manifest = _parent_manifest(parent)
    pair = pair_digest(kept_pair_dir(parent, command.frames) / KEPT_CHECKPOINT)
    cfg.fork = fork_node(parent, command.frames, command.seed, arm, manifest, pair)
    run_dir = command.run_dir or fork_run_dir(cfg)
    return cfg, run_dir


def fork_node(
    parent: Path, frames: int, seed: int, arm: str, manifest: dict[str, Any], pair: str
) -> dict:
    """The `fork` node of a fork's config: what it was forked from (`pair`: `pair_digest` of
    the kept checkpoint, so a parent retrained elsewhere cannot pass for the same one)."""
    return {
        "parent": str(parent),
        "frames": int(frames),
        "seed": int(seed),
        "arm": arm,
        "parent_config_sha256": manifest.get("config_sha256", "unknown"),
        "parent_commit": manifest.get("git", {}).get("commit", "unknown"),
        "pair_sha256": pair,
    }


def pair_digest(checkpoint: Path) -> str:
    """16 hex digits of a kept checkpoint file's sha256: which parent state a run starts from."""
    digest = hashlib.sha256()
    with open(checkpoint, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def fork_run_dir(cfg: DictConfig, root: Path = RUNS_ROOT) -> Path:
    fork = cfg.fork
    return (
        root
        / str(cfg.experiment_name)
        / "forks"
        / str(cfg.method.name)
        / str(cfg.env.task)
        / f"seed{int(cfg.seed)}"
        / f"frames{int(fork.frames)}"
        / str(fork.arm)
        / f"fork_seed{int(fork.seed)}"
    )


def _parent_manifest(parent: Path) -> dict[str, Any]:
    path = parent / MANIFEST_FILE
    if not path.is_file():
        raise ForkError(f"fork.parent={parent} has no {MANIFEST_FILE}")
    try:
        content = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        raise ForkError(f"{path}: unreadable ({error})") from None
    if content.get("config") is not None and content.get("config_sha256") != config_hash(
        content["config"]
    ):
        raise ForkError(f"{path}: config_sha256 does not match its config")
    return content


def start_checkpoint(cfg: DictConfig) -> Path:
    """The parent's kept checkpoint a fork's first start restores."""
    return kept_pair_dir(Path(cfg.fork.parent), int(cfg.fork.frames)) / KEPT_CHECKPOINT


def identity(cfg: DictConfig | dict) -> dict[str, Any]:
    """What names a fork in tables: parent folder, N, arm, fork seed (None for a non-fork)."""
    fork = cfg.get("fork") if cfg is not None else None
    if not fork:
        return {}
    return {k: fork[k] for k in ("parent", "frames", "arm", "seed")}
