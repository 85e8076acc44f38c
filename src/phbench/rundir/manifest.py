"""manifest.json and .hydra/config.yaml: a run's provenance (commit, package versions, device,
every start of its training) and the resolved config it is checked against on resume.

A config change that alters what a run computes refuses the resume (`config_changes`); keys that
only say how it executes (`RUNTIME_KEYS`) may change, and keys added after runs were recorded are
read with the value that reproduces them (`ADDED_KEY_DEFAULTS`)."""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import re
import subprocess
from collections.abc import Iterable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from phbench.rundir.records import (
    HYDRA_CONFIG,
    MANIFEST_FILE,
    RecordError,
    atomic_write_json,
    atomic_write_text,
    read_json_object,
)

VERSIONED_PACKAGES: tuple[str, ...] = ("torch", "lightning", "mujoco", "dm-control", "hydra-core")


def config_hash(config: Mapping[str, Any]) -> str:
    """sha256 of the config as canonical JSON (sorted keys, no whitespace)."""
    canonical = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def git_state(cwd: Path | str | None = None) -> dict[str, Any]:
    """Commit and dirty flag of the git checkout holding `cwd` (default: this package).

    Returns ``{"commit": "unknown", "dirty": "unknown"}`` when git or the checkout is absent
    (e.g. an installed wheel). Untracked files do not count as dirty: run folders and caches live
    in the work tree.
    """
    cwd = Path(cwd) if cwd is not None else Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10
        )
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return {"commit": "unknown", "dirty": "unknown"}
    if commit.returncode != 0 or status.returncode != 0:
        return {"commit": "unknown", "dirty": "unknown"}
    return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip())}


def package_versions(names: Iterable[str] = VERSIONED_PACKAGES) -> dict[str, str]:
    """Installed distribution versions; "not installed" for an absent one."""
    versions = {}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


# Keys that only say how a run executes or where it is filed, not what it computes; they may
# change on resume (a run folder moved to another experiment is still the same run).
RUNTIME_KEYS = (
    "torch_threads",
    "compile_norms",
    "compile",
    "cpu_bf16",
    "resume",
    "deterministic",
    "device",
    "logger",
    "experiment_name",
    "keep_checkpoints",
    "stop_after_frames",
    "paired",  # the paired experiment's plan (configs/experiment/stage2_paired.yaml)
)


def _flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat |= _flatten(value, f"{name}.")
        else:
            flat[name] = value
    return flat


# Keys added to the configs after runs were recorded, each with the value that reproduces what
# a run did before the key existed. A recorded config without such a key is read as holding
# this value, so a run started before the key was added still resumes (and still counts as the
# same cell) when the new default keeps the old behaviour; an override to another value is a
# change like any other. A new key whose default changes what is computed does not belong here.
ADDED_KEY_DEFAULTS: dict[str, Any] = {
    "method.constraints.kind": "energy",
    "env.shadows": True,
    "env.antialias": True,
}


def fill_added_keys(cfg: Any) -> Any:
    """A recorded config (an OmegaConf DictConfig, changed in place and returned) with each
    `ADDED_KEY_DEFAULTS` key it lacks set to its default, where the key's parent node exists:
    a run recorded before a key was added, rebuilt as the current code reads it."""
    from omegaconf import OmegaConf

    for key, value in ADDED_KEY_DEFAULTS.items():
        parent, _, _ = key.rpartition(".")
        if OmegaConf.select(cfg, parent) is not None and OmegaConf.select(cfg, key) is None:
            OmegaConf.update(cfg, key, value, force_add=True)
    return cfg


def config_changes(previous: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """Dotted keys whose values differ between two resolved configs, as "key: old -> new"
    (a missing key shows as <unset>), ignoring `RUNTIME_KEYS`. A key the recorded config lacks
    is read from `ADDED_KEY_DEFAULTS` when it is listed there."""
    old, new = _flatten(previous), _flatten(current)
    old = {key: ADDED_KEY_DEFAULTS[key] for key in new if key in ADDED_KEY_DEFAULTS} | old
    return [
        f"{key}: {old.get(key, '<unset>')} -> {new.get(key, '<unset>')}"
        for key in sorted(set(old) | set(new))
        if key.split(".")[0] not in RUNTIME_KEYS
        and (key in old, old.get(key)) != (key in new, new.get(key))
    ]


def write_run_config(run_dir: Path | str, config: Mapping[str, Any]) -> None:
    """.hydra/config.yaml: the resolved config, atomically. Written by phbench-train rather
    than Hydra (`hydra.output_subdir: null`) so that a refused command cannot overwrite the
    config of the run it was refused for."""
    from omegaconf import OmegaConf

    path = Path(run_dir) / HYDRA_CONFIG
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, OmegaConf.to_yaml(OmegaConf.create(dict(config))))


def recorded_config(run_dir: Path | str) -> dict[str, Any] | None:
    """The resolved config in the run's manifest.json; None if there is none (a new run, or a
    manifest written before configs were recorded)."""
    path = Path(run_dir) / MANIFEST_FILE
    if not path.exists():
        return None
    return read_json_object(path).get("config")


def write_manifest(
    run_dir: Path | str,
    config_dict: Mapping[str, Any],
    budget_name: str,
    device: str,
    deviations: Iterable[str] = (),
) -> dict[str, Any]:
    """Write manifest.json (provenance of the run) and return its content.

    Args:
        run_dir: The run folder.
        config_dict: The resolved config as plain containers (e.g. OmegaConf.to_container).
        budget_name: Name of the budget preset (smoke, cpu, paper).
        device: Human-readable device, e.g. "cpu" or "NVIDIA H100 80GB HBM3".
        deviations: What this run does differently from the papers and reference code, one
            line each, pointing at the document that explains it (`phbench.train`
            `run_deviations`): a run says what it was.

    The top-level `git`, `device` and `start_time_utc` are those of this start; `segments` lists
    every start of the run's training in order (the first, then each resume, each with its time,
    device and git state), so a run resumed on another machine or commit says so.
    """
    path = Path(run_dir) / MANIFEST_FILE
    segment = {
        "start_time_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "device": device,
        "git": git_state(),
    }
    manifest = {
        "git": segment["git"],
        "versions": package_versions(),
        "device": device,
        "config_sha256": config_hash(config_dict),
        "config": dict(config_dict),  # what a resumed or rerun command is checked against
        "budget": budget_name,
        "deviations": list(deviations),
        "start_time_utc": segment["start_time_utc"],
        "segments": [*_earlier_segments(path), segment],
    }
    atomic_write_json(path, manifest)
    return manifest


def _earlier_segments(path: Path) -> list[dict[str, Any]]:
    """The starts recorded in an existing manifest (`starts`)."""
    if not path.exists():
        return []
    try:
        earlier = read_json_object(path)
    except RecordError:
        return []  # unreadable: its history is lost, the new start is still recorded
    return starts(earlier)


def starts(manifest: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Every start of a run's training a manifest records: its ``segments``; for a manifest older
    than them, one start from its top-level keys (which are its last start's)."""
    if "segments" in manifest:
        return list(manifest["segments"])
    keys = ("start_time_utc", "device", "git")
    return [{k: manifest[k] for k in keys if k in manifest}]


_BF16_KERNELS_NOTE = re.compile(r", (native|emulated) bf16 kernels$")


def machine_of(device: str) -> str | None:
    """The machine a manifest's device line names (`phbench.build.describe_device`), without its
    bf16-kernel note: "cpu (AMD EPYC)" of "cpu (AMD EPYC), emulated bf16 kernels", a GPU's name
    as it is; None for the bare "cpu" of manifests written before the processor was named."""
    name = _BF16_KERNELS_NOTE.sub("", device)
    return None if name == "cpu" else name


def trained_on(folder: Path | str) -> str | None:
    """The machine (`machine_of`) that every start of a run (`starts`) trained on. None when the
    manifest is missing or unreadable, a start does not name its machine, or the starts ran on
    different ones. `folder`: a run folder or a score folder (which holds a copy)."""
    try:
        manifest = read_json_object(Path(folder) / MANIFEST_FILE)
    except RecordError:
        return None
    machines = {machine_of(str(start.get("device", "cpu"))) for start in starts(manifest)}
    return machines.pop() if len(machines) == 1 else None
