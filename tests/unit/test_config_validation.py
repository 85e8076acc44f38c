"""The composed config is checked before a run starts (phbench.config_schema): bad values are
refused naming key, value and what is valid; every shipped config passes; every number and flag
in them is declared."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from phbench.config_schema import (
    SCHEMA,
    config_problems,
    declared_key,
    flatten,
    method_rules,
    schema_of,
)
from phbench.paths import CONFIG_DIR, config_choices
from tests.helpers import REPO

BUDGETS = config_choices("budget")
METHODS = config_choices("method")
MODELS = config_choices("model")
EXPERIMENTS = config_choices("experiment")
LOGGERS = config_choices("logger")


def compose_many(*override_lists: list[str]) -> list[dict]:
    """Resolved containers of several compositions under one Hydra initialisation."""
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return [
            OmegaConf.to_container(
                compose("train", overrides=overrides), resolve=True, throw_on_missing=False
            )
            for overrides in override_lists
        ]


# (overrides as a user types them, the key the one-line message must name, valid text expected)
BAD_VALUES = [
    ("budget.env_frames=-5", "budget.env_frames=-5", "an integer >= 1"),
    ("budget.env_frames=0", "budget.env_frames=0", "an integer >= 1"),
    ("budget.env_frames=1.5e3", "budget.env_frames=1500.0", "an integer >= 1"),
    ("budget.eval_every_frames=0", "budget.eval_every_frames=0", ">= 1"),
    ("budget.eval_episodes=0", "budget.eval_episodes=0", ">= 1"),
    ("budget.checkpoint_every_frames=-300", "budget.checkpoint_every_frames=-300", ">= 1"),
    ("budget.train_start_frames=-1", "budget.train_start_frames=-1", ">= 0"),
    ("budget.train_start_frames=600", "budget.train_start_frames=600", "less than"),
    ("train.batch_size=0", "train.batch_size=0", "an integer >= 1"),
    ("train.batch_length=0", "train.batch_length=0", "an integer >= 1"),
    ("train.train_ratio=-1", "train.train_ratio=-1", "a number > 0"),
    ("train.train_ratio=0", "train.train_ratio=0", "a number > 0"),
    ("train.train_ratio=inf", "train.train_ratio=inf", "a number > 0"),
    ("train.replay_capacity=10", "train.replay_capacity=10", "at least"),
    ("train.env_num=0", "train.env_num=0", ">= 1"),
    ("train.eval_env_num=-1", "train.eval_env_num=-1", ">= 1"),
    ("env.time_limit=0", "env.time_limit=0", ">= 1"),
    ("env.action_repeat=0", "env.action_repeat=0", ">= 1"),
    ("env.image_size=60", "env.image_size=60", "a multiple of 2^4 = 16"),
    ("env.camera=-1", "env.camera=-1", "an integer >= 0 or null"),
    ("env.task=walker_fly", "env.task=walker_fly", "a dm_control suite task"),
    ("optim.lr=0", "optim.lr=0", "a number > 0"),
    ("optim.lr=-4e-5", "optim.lr=-4e-05", "a number > 0"),
    ("optim.warmup=0", "optim.warmup=0", "an integer >= 1"),
    ("optim.betas=[0.9,1.0]", "optim.betas.1=1.0", "a number in [0, 1)"),
    ("optim.eps=-1", "optim.eps=-1", ">= 0"),
    ("optim.agc=0", "optim.agc=0", "> 0"),
    ("kl_free=-1", "kl_free=-1", ">= 0"),
    ("loss_scales.dyn=-0.5", "loss_scales.dyn=-0.5", ">= 0"),
    ("model.units=0", "model.units=0", ">= 1"),
    ("model.encoder.depth=0", "model.encoder.depth=0", ">= 1"),
    ("model.encoder.mults=[2,3,0,4]", "model.encoder.mults.2=0", ">= 1"),
    ("model.rssm.deter=0", "model.rssm.deter=0", ">= 1"),
    ("model.rssm.classes=300", "model.rssm.classes=300", "an integer in [1, 256]"),
    ("model.rssm.blocks=3", "model.rssm.blocks=3", "a divisor of model.rssm.deter=64"),
    ("model.rssm.unimix=1.0", "model.rssm.unimix=1.0", "[0, 1)"),
    ("model.behavior.horizon=0", "model.behavior.horizon=0", ">= 1"),
    ("model.behavior.lam=1.5", "model.behavior.lam=1.5", "[0, 1]"),
    ("model.behavior.gamma_horizon=0.5", "model.behavior.gamma_horizon=0.5", ">= 1"),
    ("torch_threads=0", "torch_threads=0", "an integer >= 1 or null"),
    ("seed=-1", "seed=-1", "an integer in [0, 429495]"),
    ("precision=8", "precision=8", "valid choices: 32, bf16-mixed, 16-mixed"),
    ("precision=16", "precision=16", "valid choices: 32, bf16-mixed, 16-mixed"),
    ("device=tpu", "device=tpu", "valid choices: auto, cpu, cuda"),
    ("deterministic=maybe", "deterministic=maybe", "true or false"),
    ("logger.log_every=0", "logger.log_every=0", ">= 1"),
    ("train.batch_size=???", "train.batch_size has no value", "an integer >= 1"),
]


@pytest.mark.parametrize(("override", "named", "valid"), BAD_VALUES, ids=[c[0] for c in BAD_VALUES])
def test_bad_value_is_refused_naming_key_value_and_range(override, named, valid) -> None:
    (config,) = compose_many(["budget=smoke", override])
    problems = config_problems(config)
    assert len(problems) == 1, problems
    assert problems[0].startswith(named) and valid in problems[0], problems[0]


@pytest.mark.parametrize(
    ("method", "override", "named"),
    [
        ("ph_dreamer", "method.stage2_fraction=1.5", "method.stage2_fraction=1.5"),
        ("ph_dreamer_wo_explicit", "method.energy.decay=1.0", "method.energy.decay=1.0"),
        ("dreamer_pro", "method.temperature=0", "method.temperature=0"),
        ("dreamer_pro", "method.sinkhorn_iters=0", "method.sinkhorn_iters=0"),
        ("hrssm", "method.mask_ratio=1.0", "method.mask_ratio=1.0"),
        ("r2dreamer", "method.loss_scales.barlow=-1", "method.loss_scales.barlow=-1"),
    ],
)
def test_bad_method_value_is_refused(method, override, named) -> None:
    (config,) = compose_many([f"method={method}", override])
    problems = config_problems(config)
    assert len(problems) == 1 and problems[0].startswith(named), problems


def test_values_on_the_boundary_are_accepted() -> None:
    configs = compose_many(
        ["train.train_ratio=0.001", "budget.train_start_frames=0", "torch_threads=1"],
        ["train.batch_length=1", "env.camera=0", "precision=32", "optim.betas=[0.0,0.999]"],
        ["model.rssm.classes=256", "model.rssm.unimix=0.0", "model.behavior.lam=1.0"],
        ["budget.env_frames=1", "budget.eval_episodes=1", "seed=429495", "env.camera=null"],
    )
    for config in configs:
        assert config_problems(config) == []


def out_of_range(rule):
    """A value the rule must refuse (derived from the rule: each declared bound is enforced)."""
    if rule.kind == "choice":
        return "not-a-choice"
    if rule.kind == "bool":
        return "maybe"
    if rule.kind == "text":
        return ""
    if rule.kind == "task":
        return "walker_fly"
    if rule.low is not None:
        return rule.low - (0 if rule.open_low else 1)
    return rule.high + (0 if rule.open_high else 1)


def test_every_declared_key_refuses_a_value_outside_its_rule(shipped) -> None:
    """For each entry of SCHEMA and of every method module's CONFIG_RULES, in a shipped config
    that has such a key, a value just outside the declared range or choices is refused by one
    message that starts with that key; and every entry is some shipped config's key (no rule for
    a key nobody has)."""
    tested = set()  # (whose rule: "shared" or the method's _target_, pattern)
    for config in shipped.values():
        schema, target = schema_of(config), config["method"]["_target_"]
        for key in flatten(config):
            pattern = declared_key(key, schema)
            owner = "shared" if pattern in SCHEMA else target
            if pattern is None or (owner, pattern) in tested:
                continue
            tested.add((owner, pattern))
            bad = copy.deepcopy(config)
            _set(bad, key, out_of_range(schema[pattern]))
            problems = config_problems(bad)
            assert len(problems) == 1 and problems[0].startswith(f"{key}="), (key, problems)
    targets = {config["method"]["_target_"] for config in shipped.values()}
    declared = {("shared", p) for p in SCHEMA} | {
        (target, p) for target in targets for p in method_rules(target)
    }
    assert tested == declared


def _set(config: dict, key: str, value) -> None:
    *parents, last = key.split(".")
    node = config
    for part in parents:
        node = node[int(part)] if isinstance(node, list) else node[part]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


@pytest.fixture(scope="module")
def shipped() -> dict[tuple[str, str, str], dict]:
    """Every budget x method x model, every experiment and every logger.

    A method file only fills `method`, a model file only `model`, and a budget (a global
    package) overrides the model choice and sets keys outside both: so each budget is composed
    once and every method and model node composed once is put in it, instead of composing all
    products (a quarter of a second each)."""
    budgets = dict(zip(BUDGETS, compose_many(*[[f"budget={b}"] for b in BUDGETS]), strict=True))
    methods = compose_many(*[[f"method={m}"] for m in METHODS])
    models = compose_many(*[[f"model={m}"] for m in MODELS])
    configs = {}
    for budget, base in budgets.items():
        for method, method_cfg in zip(METHODS, methods, strict=True):
            for model, model_cfg in zip(MODELS, models, strict=True):
                config = copy.deepcopy(base)
                config["method"], config["model"] = method_cfg["method"], model_cfg["model"]
                config["run_name"] = f"{method}/{config['env']['task']}/seed{config['seed']}"
                configs[(budget, method, model)] = config
    # experiments set keys of every package (cpu_study: budget, threads): each as it composes
    overrides = [[f"experiment={e}"] for e in EXPERIMENTS]
    for experiment, config in zip(EXPERIMENTS, compose_many(*overrides), strict=True):
        configs[(config["budget"]["name"], f"experiment={experiment}", "")] = config
    loggers = compose_many(*[[f"logger={g}"] for g in LOGGERS])
    for logger, config in zip(LOGGERS, loggers, strict=True):
        configs[("smoke", f"logger={logger}", "")] = config
    # a fork of a paired experiment's parent, with a kept pair asked for (phbench.fork)
    from phbench.fork import fork_node

    fork = copy.deepcopy(configs[("cpu", "experiment=stage2_paired", "")])
    fork["keep_checkpoints"] = [18_000]
    fork["fork"] = fork_node(
        Path("parent"), 16_000, 1, "frozen", {"config_sha256": "0" * 64}, "0" * 16
    )
    configs[("cpu", "fork", "")] = fork
    # each budget as composed with its own model, checked against the substitution above
    for budget, base in budgets.items():
        assert configs[(budget, base["method"]["name"], base["model"]["name"])] == base
    return configs


def test_every_shipped_config_passes(shipped) -> None:
    bad = {combo: problems for combo, c in shipped.items() if (problems := config_problems(c))}
    assert bad == {}


def test_every_number_and_flag_in_the_shipped_configs_is_declared(shipped) -> None:
    """A new numeric or boolean key gets checked by being declared: a shared one in
    config_schema.SCHEMA, a method's own in its module's CONFIG_RULES."""
    undeclared = {
        key
        for config in shipped.values()
        for key, value in flatten(config).items()
        if isinstance(value, bool | int | float) and declared_key(key, schema_of(config)) is None
    }
    assert undeclared == set(), (
        f"declare these keys in config_schema.SCHEMA or the method's CONFIG_RULES: {undeclared}"
    )


# -- through the command line (each start imports torch and Lightning: seconds) ----------------


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "phbench.train", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,  # train_ratio=-1 used to hang (collect forever): this bounds the test
    )


@pytest.mark.slow
def test_cli_refuses_bad_values_with_exit_2_one_line_and_no_folder(tmp_path: Path) -> None:
    """train_ratio=-1 used to collect forever and precision=8 to end in a traceback."""
    run_dir = tmp_path / "run"
    proc = run_cli(
        "budget=smoke", "train.train_ratio=-1", "precision=8", f"hydra.run.dir={run_dir}"
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "phbench-train: invalid config: precision=8 (valid choices: 32, bf16-mixed, 16-mixed); "
        "train.train_ratio=-1 (valid: a number > 0)"
    ]
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_cli_multirun_job_with_bad_value_leaves_no_run_folder(tmp_path: Path) -> None:
    """A sweep's jobs are checked one by one (after Hydra made the job folder, which goes)."""
    sweep = tmp_path / "sweep"
    proc = run_cli(
        "-m", "budget=smoke", "train.batch_size=0", "seed=0,1", f"hydra.sweep.dir={sweep}"
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == (
        "phbench-train: invalid config: train.batch_size=0 (valid: an integer >= 1)"
    )
    assert [p.name for p in sweep.iterdir()] == ["multirun.yaml"]  # Hydra's sweep record only
