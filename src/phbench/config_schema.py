"""What a composed phbench-train config may hold: every checked key with its range or choices.

`SCHEMA` maps the dotted keys every config shares (``*`` stands for any one key or list index) to
a `Rule`; each method module declares the rules of its own hyperparameters beside its
`DEVIATIONS`, as `CONFIG_RULES` keyed relative to ``method.`` (`method_rules`). A key that holds
a number or a flag is checked by being declared in one of the two
(`tests/unit/test_config_validation` fails on an undeclared one). `CROSS_RULES` relate keys to
each other. `config_problems` returns one message per problem, each naming the key, the value
given and what is valid, so that phbench-train can refuse a bad config before a run folder, an
env or a model exists.

Nothing here imports torch or dm_control at import time; `method_rules` imports the method's
module (and with it torch), the task check dm_control's suite names.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, OmegaConf

MISSING = "???"
# env seeds are seed * 10_000 + 5_000 + worker (build.env_seed) and must fit numpy's uint32.
MAX_SEED = (2**32 - 10_000) // 10_000


@dataclass(frozen=True)
class Rule:
    """The values one key accepts.

    kind: "int" (bool excluded), "float" (any int or float), "bool", "choice" (compared as
    text, so `precision=32` given as an int matches "32"), "text" (non-empty) or "task" (a
    dm_control suite task). `low`/`high` bound numbers (`open_low`/`open_high`: strictly);
    `nullable` also accepts null; a key that is not `required` is checked only where present
    (method-specific keys).
    """

    kind: str
    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    choices: tuple[str, ...] = ()
    nullable: bool = False
    required: bool = True

    def describe(self) -> str:
        if self.kind == "choice":
            text = f"one of {', '.join(self.choices)}"
        elif self.kind == "bool":
            text = "true or false"
        elif self.kind == "text":
            text = "a non-empty string"
        elif self.kind == "task":
            text = "a dm_control suite task such as walker_walk"
        else:
            noun = "an integer" if self.kind == "int" else "a number"
            text = noun + self._bounds()
        return text + (" or null" if self.nullable else "")

    def valid(self) -> str:
        """What an error message says is valid, e.g. "valid: an integer >= 1"."""
        if self.kind == "choice":
            listed = ", ".join(self.choices) + (", null" if self.nullable else "")
            return f"valid choices: {listed}"
        return f"valid: {self.describe()}"

    def _bounds(self) -> str:
        low, high = self.low, self.high
        if low is not None and high is not None:
            left, right = "(" if self.open_low else "[", ")" if self.open_high else "]"
            return f" in {left}{_number(low)}, {_number(high)}{right}"
        if low is not None:
            return f" {'>' if self.open_low else '>='} {_number(low)}"
        if high is not None:
            return f" {'<' if self.open_high else '<='} {_number(high)}"
        return ""

    def accepts(self, value: Any) -> bool:
        if value is None:
            return self.nullable
        if self.kind == "bool":
            return isinstance(value, bool)
        if self.kind == "choice":
            return not isinstance(value, bool) and str(value) in self.choices
        if self.kind == "text":
            return isinstance(value, str) and value != ""
        if self.kind == "task":
            return isinstance(value, str) and _is_task(value)
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if self.kind == "int" and not isinstance(value, int):
            return False
        if not math.isfinite(value):
            return False
        if self.low is not None and (value <= self.low if self.open_low else value < self.low):
            return False
        return not (
            self.high is not None and (value >= self.high if self.open_high else value > self.high)
        )


def _number(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(x)


def _is_task(name: str) -> bool:
    from phbench.envs.dmc import resolve_task

    try:
        resolve_task(name)
    except ValueError:
        return False
    return True


def integer(low: int | None = None, high: int | None = None, **kw: Any) -> Rule:
    return Rule("int", low, high, **kw)


def number(
    low: float | None = None,
    high: float | None = None,
    *,
    above: float | None = None,
    below: float | None = None,
    **kw: Any,
) -> Rule:
    """A finite number in [low, high]; `above`/`below` give strict bounds instead."""
    return Rule(
        "float",
        above if above is not None else low,
        below if below is not None else high,
        open_low=above is not None,
        open_high=below is not None,
        **kw,
    )


def flag(**kw: Any) -> Rule:
    return Rule("bool", **kw)


def one_of(*choices: str, **kw: Any) -> Rule:
    return Rule("choice", choices=choices, **kw)


def text(**kw: Any) -> Rule:
    return Rule("text", **kw)


FRACTION = number(0.0, 1.0)
POSITIVE = integer(1)
COUNT = integer(0)
SCALE = number(0.0)  # a loss weight: 0 switches the term off
EMA_RATE = number(above=0.0, high=1.0)
OPTIONAL = dict(required=False)  # keys only some configs hold (a logger's, a fork's)

SCHEMA: dict[str, Rule] = {
    # run
    "seed": integer(0, MAX_SEED),
    "deterministic": flag(),
    "experiment_name": text(),
    "device": one_of("auto", "cpu", "cuda"),
    "precision": one_of("32", "bf16-mixed", "16-mixed"),
    "cpu_bf16": one_of("auto", "native", "emulated"),
    "compile_norms": flag(),
    "compile": flag(),
    "torch_threads": integer(1, nullable=True),
    "resume": flag(),
    "keep_checkpoints.*": integer(1),
    "stop_after_frames": integer(1, nullable=True),
    # the paired experiment's plan (reproduce/paired.py; only in its runs' configs)
    "paired.frames": integer(1, **OPTIONAL),
    "paired.eval_episodes": integer(1, **OPTIONAL),
    "paired.arms.*.fork_seeds.*": integer(0, MAX_SEED - 1, **OPTIONAL),
    # a fork's origin (phbench.fork; only in forks' configs)
    "fork.parent": text(**OPTIONAL),
    "fork.frames": integer(1, **OPTIONAL),
    "fork.seed": integer(0, MAX_SEED - 1, **OPTIONAL),
    "fork.arm": text(**OPTIONAL),
    "fork.parent_config_sha256": text(**OPTIONAL),
    "fork.parent_commit": text(**OPTIONAL),
    "fork.pair_sha256": text(**OPTIONAL),
    # replay and the update schedule
    "train.batch_size": POSITIVE,
    "train.batch_length": POSITIVE,
    "train.train_ratio": number(above=0.0),
    "train.replay_capacity": POSITIVE,
    "train.env_num": POSITIVE,
    "train.eval_env_num": POSITIVE,
    # optimiser (LaProp + AGC)
    "optim.lr": number(above=0.0),
    "optim.betas.*": number(0.0, below=1.0),
    "optim.eps": number(0.0),
    "optim.warmup": POSITIVE,  # lr ramps over (n + 1) / warmup
    "optim.agc": number(above=0.0),
    "optim.agc_pmin": number(above=0.0),
    "kl_free": number(0.0),
    "loss_scales.*": SCALE,
    # env
    "env.task": Rule("task"),
    "env.image_size": POSITIVE,
    "env.action_repeat": POSITIVE,
    "env.time_limit": POSITIVE,
    "env.camera": integer(0, nullable=True),
    "env.shadows": flag(),
    "env.antialias": flag(),
    # model
    "model.name": text(),
    "model.units": POSITIVE,
    "model.encoder.depth": POSITIVE,
    "model.encoder.mults.*": POSITIVE,
    "model.encoder.kernel": POSITIVE,
    "model.rssm.stoch": POSITIVE,
    "model.rssm.classes": integer(1, 256),  # replay stores class indices as uint8
    "model.rssm.deter": POSITIVE,
    "model.rssm.hidden": POSITIVE,
    "model.rssm.blocks": POSITIVE,
    "model.rssm.img_layers": POSITIVE,
    "model.rssm.obs_layers": POSITIVE,
    "model.rssm.unimix": number(0.0, below=1.0),
    "model.behavior.horizon": POSITIVE,
    "model.behavior.gamma_horizon": number(1.0),  # gamma = 1 - 1 / gamma_horizon
    "model.behavior.lam": FRACTION,
    "model.behavior.entropy": number(0.0),
    "model.behavior.slow_fraction": EMA_RATE,
    # budget (env frames, action repeat included)
    "budget.name": text(),
    "budget.env_frames": POSITIVE,
    "budget.eval_every_frames": POSITIVE,
    "budget.eval_episodes": POSITIVE,
    "budget.checkpoint_every_frames": POSITIVE,
    "budget.train_start_frames": COUNT,
    # logger
    "logger.kind": one_of("csv", "tensorboard", "wandb"),
    "logger.log_every": POSITIVE,
    "logger.mode": one_of("offline", "online", **OPTIONAL),
    "logger.project": text(**OPTIONAL),
    # method: the shared keys; each method module declares its own (`CONFIG_RULES`)
    "method.name": text(),
    "method.loss_scales.*": SCALE,
}


def _window_fits_replay(c: Mapping[str, Any]) -> str | None:
    train = c["train"]
    need = (train["batch_length"] + 1) * train["env_num"]
    if train["replay_capacity"] < need:
        return (
            f"train.replay_capacity={train['replay_capacity']} (valid: at least "
            f"(train.batch_length + 1) * train.env_num = {need}, one sampled window per env)"
        )
    return None


def _blocks_divide_deter(c: Mapping[str, Any]) -> str | None:
    rssm = c["model"]["rssm"]
    if rssm["deter"] % rssm["blocks"]:
        return (
            f"model.rssm.blocks={rssm['blocks']} (valid: a divisor of "
            f"model.rssm.deter={rssm['deter']}, the block GRU's width)"
        )
    return None


def _image_fits_encoder(c: Mapping[str, Any]) -> str | None:
    size, stages = c["env"]["image_size"], len(c["model"]["encoder"]["mults"])
    if size % 2**stages:
        return (
            f"env.image_size={size} (valid: a multiple of 2^{stages} = {2**stages}, "
            f"one halving per entry of model.encoder.mults)"
        )
    return None


def _updates_start_within_budget(c: Mapping[str, Any]) -> str | None:
    budget = c["budget"]
    if budget["train_start_frames"] >= budget["env_frames"]:
        return (
            f"budget.train_start_frames={budget['train_start_frames']} (valid: less than "
            f"budget.env_frames={budget['env_frames']}, else no update is made)"
        )
    return None


CROSS_RULES: tuple[Callable[[Mapping[str, Any]], str | None], ...] = (
    _window_fits_replay,
    _blocks_divide_deter,
    _image_fits_encoder,
    _updates_start_within_budget,
)
"""Checks over several keys, run only when every single-key rule holds; each returns
"key=value (valid: ...)" or None."""


def flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Dotted keys of every leaf; list items are keyed by their index (``a.b.0``)."""
    flat: dict[str, Any] = {}
    items = config.items() if isinstance(config, Mapping) else enumerate(config)
    for key, value in items:
        name = f"{prefix}{key}"
        if isinstance(value, Mapping | list | tuple) and len(value):
            flat |= flatten(value, f"{name}.")
        else:
            flat[name] = value
    return flat


def method_rules(target: str | None) -> dict[str, Rule]:
    """The rules the module of a method's `_target_` declares for its own keys (its
    `CONFIG_RULES`, keyed relative to ``method.``), as dotted keys; {} for none."""
    if not target or "." not in str(target):
        return {}
    module = importlib.import_module(str(target).rpartition(".")[0])
    return {f"method.{key}": rule for key, rule in getattr(module, "CONFIG_RULES", {}).items()}


def schema_of(config: Mapping[str, Any]) -> dict[str, Rule]:
    """Every rule that applies to a config: the shared `SCHEMA` and its method's rules."""
    method = config.get("method")
    target = method.get("_target_") if isinstance(method, Mapping) else None
    return SCHEMA | method_rules(target)


def declared_key(key: str, schema: Mapping[str, Rule] = SCHEMA) -> str | None:
    """The `schema` entry of a dotted key: the key itself, else a pattern whose ``*`` parts
    match (``optim.betas.*`` for ``optim.betas.1``); None for an undeclared key."""
    if key in schema:
        return key
    parts = key.split(".")
    for pattern in schema:
        pattern_parts = pattern.split(".")
        if len(pattern_parts) == len(parts) and all(
            p in ("*", k) for p, k in zip(pattern_parts, parts, strict=True)
        ):
            return pattern
    return None


def rule_for(key: str, schema: Mapping[str, Rule] = SCHEMA) -> Rule | None:
    """The rule of a dotted key (`declared_key`), or None."""
    pattern = declared_key(key, schema)
    return None if pattern is None else schema[pattern]


def _shown(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


def config_problems(config: DictConfig | Mapping[str, Any]) -> list[str]:
    """Every problem of a composed config, as "key=value (valid: ...)" or "key has no value
    (...)"; [] for a config phbench-train can run."""
    if isinstance(config, DictConfig):
        config = OmegaConf.to_container(config, resolve=True, throw_on_missing=False)
    flat = flatten(config)
    try:
        schema = schema_of(config)
    except ImportError as error:
        return [f"method._target_={config['method'].get('_target_')} cannot be imported ({error})"]
    problems = []
    for key, rule in schema.items():
        if "*" not in key and rule.required and key not in flat:
            problems.append(f"{key} is not set ({rule.valid()})")
    for key, value in flat.items():
        rule = rule_for(key, schema)
        if rule is None:
            continue
        if value == MISSING:
            problems.append(f"{key} has no value ({rule.valid()})")
        elif not rule.accepts(value):
            problems.append(f"{key}={_shown(value)} ({rule.valid()})")
    if not problems:
        problems = [p for check in CROSS_RULES if (p := check(config)) is not None]
    return problems


def problem_line(problems: list[str]) -> str:
    """The one line (after "phbench-train: ") printed for a refused config."""
    return "invalid config: " + "; ".join(problems)
