"""What the configs say about methods and experiments, read for the tables and figures.

The method and experiment configs are the one source of the row lists, their order and the
display names: ``configs/method/<id>.yaml`` gives ``display_name`` (a variant's file inherits
its parent's through ``defaults``), ``configs/experiment/<name>.yaml`` gives the sweep grid
(methods x tasks x seeds), its runs folder (``experiment_name``) and, where it sets one, its
budget. A method config added to the folder and to an experiment appears in that
experiment's tables without any change here.

Only the column headers of the tasks (the paper's abbreviations) live here: no config holds them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from phbench.paths import CONFIG_DIR

PH_METHOD = "ph_dreamer"  # the paper's method; its variants are the ablations
PAPER_EXPERIMENT = "table1"  # its grid is the paper's Table 1: row order and the six tasks
TASK_LABELS = {
    "cheetah_run": "Cheetah-Run",
    "walker_stand": "Walker-S",
    "reacher_easy": "Reacher-E",
    "hopper_hop": "Hopper-Hop",
    "walker_walk": "Walker-W",
    "walker_run": "Walker-R",
    "avg": "Avg",
}
GRID_KEYS = ("method", "env.task", "seed")
# Colour-blind-safe qualitative colours (Okabe-Ito and Tol's muted); a method keeps its colour
# across figures and regenerations because it is indexed by the method's place in
# `method_order`, not by which methods a figure happens to show.
PALETTE = (
    "#E69F00",  # the paper's Table 1 order: DreamerV3
    "#CC79A7",  # Dreamer-InfoNCE
    "#009E73",  # HRSSM
    "#999933",  # DreamerPro
    "#0072B2",  # R2-Dreamer
    "#D55E00",  # PH-Dreamer
    "#56B4E9",  # then the ablations and variants, in the order the experiments list them
    "#882255",
    "#44AA99",
    "#332288",
    "#000000",
    "#AA4499",
)


def sweep_values(key: str, text: str) -> list[str]:
    """The values a Hydra sweep string stands for: ``a,b`` -> [a, b], ``range(0,3)`` -> 0, 1, 2."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    override = OverridesParser.create().parse_overrides([f"{key}={text}"])[0]
    if override.is_sweep_override():
        return [str(v) for v in override.sweep_string_iterator()]
    return [override.get_value_element_as_str()]


@functools.cache
def _yaml(path: Path) -> dict[str, Any]:
    content = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    if not isinstance(content, dict):
        raise ValueError(f"{path}: expected a mapping")
    return content


def method_ids(config_dir: Path = CONFIG_DIR) -> list[str]:
    """Ids of every ``configs/method/<id>.yaml``, sorted."""
    return sorted(path.stem for path in (Path(config_dir) / "method").glob("*.yaml"))


def method_parents(method: str, config_dir: Path = CONFIG_DIR) -> list[str]:
    """The method configs `method`'s file builds on through ``defaults`` (nearest first)."""
    path = Path(config_dir) / "method" / f"{method}.yaml"
    if not path.exists():
        return []
    parents = []
    for entry in _yaml(path).get("defaults") or []:
        if isinstance(entry, str) and entry != "_self_":
            parents.append(entry)
            parents += method_parents(entry, config_dir)
    return parents


def display_name(method: str, config_dir: Path = CONFIG_DIR) -> str:
    """``display_name`` of the method config (or of the config it builds on); else the id."""
    for name in (method, *method_parents(method, config_dir)):
        path = Path(config_dir) / "method" / f"{name}.yaml"
        if path.exists() and _yaml(path).get("display_name"):
            return str(_yaml(path)["display_name"])
    return method


def is_variant_of(method: str, base: str, config_dir: Path = CONFIG_DIR) -> bool:
    """Whether `method` is `base` or a config built on it (an ablation or variant)."""
    return method == base or base in method_parents(method, config_dir)


@dataclass(frozen=True)
class Experiment:
    """The grid of ``configs/experiment/<name>.yaml``.

    Attributes:
        name: Config name.
        experiment_name: Runs folder below the runs root (and below the scores root).
        methods: Row order.
        tasks: Column order.
        seeds: Seeds of the sweep.
        budget: The budget the experiment selects itself (``override /budget``), else None.
        paired: The plan of a paired experiment (its ``paired`` node: arms forked from kept
            pairs, reported by reproduce/paired.py instead of the grid tables), else None.
    """

    name: str
    experiment_name: str
    methods: tuple[str, ...]
    tasks: tuple[str, ...]
    seeds: tuple[int, ...]
    budget: str | None
    paired: dict[str, Any] | None = None


def experiment_names(config_dir: Path = CONFIG_DIR) -> list[str]:
    return sorted(path.stem for path in (Path(config_dir) / "experiment").glob("*.yaml"))


def experiment(name: str, config_dir: Path = CONFIG_DIR) -> Experiment:
    """Read an experiment config's grid.

    Raises:
        ValueError: Naming the valid experiments, if there is no such config.
    """
    path = Path(config_dir) / "experiment" / f"{name}.yaml"
    if not path.exists():
        raise ValueError(
            f"unknown experiment '{name}'; valid: {', '.join(experiment_names(config_dir))}"
        )
    content = _yaml(path)
    params = ((content.get("hydra") or {}).get("sweeper") or {}).get("params") or {}
    grid = {key: sweep_values(key, str(params[key])) for key in GRID_KEYS if key in params}
    budget = None
    for entry in content.get("defaults") or []:
        if isinstance(entry, dict):
            for key, value in entry.items():
                if key.replace("override ", "").strip().lstrip("/") == "budget":
                    budget = str(value)
    return Experiment(
        name=name,
        experiment_name=str(content.get("experiment_name", name)),
        methods=tuple(grid.get("method", ())),
        tasks=tuple(grid.get("env.task", ())),
        seeds=tuple(int(s) for s in grid.get("seed", ())),
        budget=budget,
        paired=content.get("paired"),
    )


def budget_frames(budget: str, config_dir: Path = CONFIG_DIR) -> int:
    """Env frames one run trains at `budget` (configs/budget/<budget>.yaml ``budget.env_frames``).

    Raises:
        ValueError: Naming the valid budgets, if there is no such config.
    """
    path = Path(config_dir) / "budget" / f"{budget}.yaml"
    if not path.exists():
        valid = sorted(p.stem for p in (Path(config_dir) / "budget").glob("*.yaml"))
        raise ValueError(f"unknown budget '{budget}'; valid: {', '.join(valid)}")
    return int(_yaml(path)["budget"]["env_frames"])


def experiment_for_folder(experiment_name: str, config_dir: Path = CONFIG_DIR) -> Experiment | None:
    """The experiment config whose runs folder is `experiment_name` and that lists the most
    methods (several paper tables share one folder), else None."""
    found = [experiment(name, config_dir) for name in experiment_names(config_dir)]
    found = [e for e in found if e.experiment_name == experiment_name]
    return max(found, key=lambda e: (len(e.methods), e.name)) if found else None


def paper_tasks(config_dir: Path = CONFIG_DIR) -> tuple[str, ...]:
    """The paper's six tasks in its column order (the Table 1 experiment's grid)."""
    return experiment(PAPER_EXPERIMENT, config_dir).tasks


def method_order(config_dir: Path = CONFIG_DIR) -> list[str]:
    """Every known method: the paper's Table 1 order, then the methods other experiments add
    (in the order they list them), then any other method config."""
    order: list[str] = []
    names = [PAPER_EXPERIMENT] + [n for n in experiment_names(config_dir) if n != PAPER_EXPERIMENT]
    for name in names:
        for method in experiment(name, config_dir).methods:
            if method not in order:
                order.append(method)
    return order + [m for m in method_ids(config_dir) if m not in order]


def method_colour(method: str, config_dir: Path = CONFIG_DIR) -> str:
    """The fixed colour of a method in every figure."""
    order = method_order(config_dir)
    index = order.index(method) if method in order else len(order) + sum(map(ord, method))
    return PALETTE[index % len(PALETTE)]


def task_label(task: str) -> str:
    return TASK_LABELS.get(task, task)
