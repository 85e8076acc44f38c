"""What phbench-train refuses before it writes anything, each as the one line it prints: an
unknown config group member or task on the command line, a composed config that breaks a rule
(`phbench.config_schema`), and combinations no run can honour. Each check returns that line, or
None when there is nothing to refuse."""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf, open_dict

from phbench.build import cpu_bf16_kernels, missing_logger_package
from phbench.config_schema import config_problems, problem_line
from phbench.envs.dmc import resolve_task
from phbench.paths import CONFIG_DIR, config_choices

GROUPS = ("method", "budget", "model", "env", "experiment", "logger")


def command_line_problem(args: list[str]) -> str | None:
    """An unknown method, budget, model, env, experiment, logger or task among the overrides."""
    for arg in args:
        key, _, value = arg.partition("=")
        key = key.lstrip("+~")
        if key in GROUPS and value:
            choices = config_choices(key)
            for item in value.split(","):  # multirun lists
                if item not in choices and not item.startswith(("glob(", "range(")):
                    return f"unknown {key} '{item}'; valid choices: {', '.join(choices)}"
        if key == "env.task" and value:
            for item in value.split(","):
                try:
                    resolve_task(item)
                except ValueError as error:
                    return str(error)
    return None


def composed_problem(args: list[str]) -> str | None:
    """The problems of a single run's config composed as Hydra will, before Hydra creates the
    run dir. Multiruns (sweep overrides, `-m`, an experiment in MULTIRUN mode) and command lines
    Hydra itself rejects are left to Hydra and to the check of each job (`run_problem`)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.types import RunMode

    if any(arg.startswith("-") for arg in args):
        return None
    try:
        if any(o.is_sweep_override() for o in OverridesParser.create().parse_overrides(args)):
            return None
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
            cfg = compose("train", overrides=args, return_hydra_config=True)
    except Exception:  # noqa: BLE001 - Hydra reports a malformed command line in its own words
        return None
    if OmegaConf.select(cfg, "hydra.mode") == RunMode.MULTIRUN:
        return None
    with open_dict(cfg):
        cfg.pop("hydra")
    problems = config_problems(cfg)
    return problem_line(problems) if problems else None


def emulated_bf16_conflict(cfg: DictConfig) -> str | None:
    """compile=true cannot keep emulated bf16 kernels' rounding (`phbench.cpu_bf16`): Inductor
    fuses the bf16 round trips away. None when the combination does not arise."""
    if not (cfg.compile and cpu_bf16_kernels(cfg) == "emulated"):
        return None
    return (
        "compile=true with emulated CPU bf16 kernels (cpu_bf16): Inductor would fuse away their "
        "bf16 rounding; use compile=false, precision=32, or cpu_bf16=native on a CPU whose "
        "oneDNN has bf16 kernels"
    )


def run_problem(cfg: DictConfig) -> str | None:
    """A run's config: its rule problems, else a combination no run can honour."""
    if problems := config_problems(cfg):
        return problem_line(problems)
    return emulated_bf16_conflict(cfg)


def logger_problem(cfg: DictConfig) -> str | None:
    """The logger's optional package, if this environment lacks it."""
    if (kind := missing_logger_package(cfg)) is not None:
        return f"logger={kind} needs the {kind} package: pip install -e '.[{kind}]'"
    return None
