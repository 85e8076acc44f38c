"""A new method is one module, one config and one card: a throwaway method written into a
temporary directory (a module with a hyperparameter of its own, its config, its card) is
composed, validated, built and trained one update, and its manifest lines are found, without
any shared file knowing of it."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from phbench.build import build_agent
from phbench.config_schema import config_problems, declared_key, flatten, schema_of
from phbench.deviations import run_deviations
from phbench.paths import CONFIG_DIR
from tests.helpers import EnvInfo, random_batch, run_updates

MODULE = '''
"""A throwaway method: R2-Dreamer whose Barlow loss is scaled by its own `wobble`."""

from baselines.r2dreamer import CONFIG_RULES as R2_RULES
from baselines.r2dreamer import R2Dreamer
from phbench.config_schema import number

CARD = "throwaway.md"  # its card, written beside it
DEVIATIONS = (f"the Barlow loss is scaled by wobble: {CARD}",)
CONFIG_RULES = {**R2_RULES, "wobble": number(0.0, 1.0)}


class Throwaway(R2Dreamer):
    def __init__(self, *, wobble: float, **kwargs) -> None:
        super().__init__(**kwargs)
        self.wobble = wobble

    def representation_losses(self, batch, wm):
        return {k: self.wobble * v for k, v in super().representation_losses(batch, wm).items()}
'''

CONFIG = """
_target_: throwaway_method.Throwaway
name: throwaway
display_name: Throwaway
barlow_lambda: 5.0e-4
wobble: 0.5
loss_scales: {barlow: 0.05}
"""


@pytest.fixture()
def throwaway(tmp_path, monkeypatch) -> Path:
    (tmp_path / "throwaway_method.py").write_text(textwrap.dedent(MODULE))
    (tmp_path / "configs" / "method").mkdir(parents=True)
    (tmp_path / "configs" / "method" / "throwaway.yaml").write_text(CONFIG)
    (tmp_path / "throwaway.md").write_text("# Throwaway\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("throwaway_method", None)


def compose_throwaway(root: Path, *overrides: str):
    search = f"hydra.searchpath=[file://{root / 'configs'}]"
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose("train", overrides=[search, "method=throwaway", "model=tiny", *overrides])


def test_a_throwaway_method_is_validated_built_and_trained(throwaway) -> None:
    cfg = compose_throwaway(throwaway)
    assert config_problems(cfg) == []
    schema = schema_of(cfg)
    assert declared_key("method.wobble", schema) == "method.wobble"
    numbers = [k for k, v in flatten(dict(cfg)).items() if isinstance(v, bool | int | float)]
    assert all(declared_key(k, schema) for k in numbers)  # its new key is declared by its module
    bad = compose_throwaway(throwaway, "method.wobble=1.5")
    assert config_problems(bad) == ["method.wobble=1.5 (valid: a number in [0, 1])"]
    assert any("wobble" in line for line in run_deviations(cfg))
    env = EnvInfo()
    agent = build_agent(cfg, env)
    assert agent.wobble == 0.5
    metrics = run_updates(agent, random_batch(agent, env))  # the contract tests' first check
    assert np.isfinite(metrics["train/loss/barlow"]) and metrics["train/loss/barlow"] > 0
    missing = [n for n, p in agent.named_parameters() if p.requires_grad and p.grad is None]
    assert not missing


def test_a_method_module_that_cannot_be_imported_is_one_problem(throwaway) -> None:
    cfg = compose_throwaway(throwaway, "method._target_=no_such_module.Method")
    (problem,) = config_problems(cfg)
    assert problem.startswith("method._target_=no_such_module.Method cannot be imported")
