"""The cpu budget as configured (model=cpu, precision=bf16-mixed, compile_norms=true) builds
every method and runs one finite update that changes the parameters.

The batch is 2 x 8 rather than the budget's 16 x 16: the model, precision and fused norms are
what is checked, and the smaller batch makes each update several times cheaper. The first case
pays torch.compile's build of the fused norm (about 20 s on a busy 2-core machine with an empty
inductor cache, a few seconds with a warm one); the other cases reuse it.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from phbench.build import build_agent
from phbench.nets.layers import compile_channel_norms
from tests.helpers import METHODS, compose_config, fit_on_batch, random_batch


@pytest.fixture(scope="module")
def cpu_config():
    return compose_config("budget=cpu")


def test_the_cpu_budget_is_what_these_tests_build(cpu_config) -> None:
    assert cpu_config.model.name == "cpu" and cpu_config.precision == "bf16-mixed"
    assert cpu_config.compile_norms is True


@pytest.mark.parametrize("method", METHODS)
def test_one_update_at_the_cpu_budget(method: str, walker_info) -> None:
    cfg = compose_config("budget=cpu", f"method={method}")
    torch.manual_seed(0)
    agent = build_agent(cfg, walker_info)
    assert compile_channel_norms(agent) > 0
    before = {n: p.detach().clone() for n, p in agent.named_parameters()}
    batch = random_batch(agent, walker_info, B=2, T=8)
    fit_on_batch(agent, batch, precision=cfg.precision)
    losses = {k: v for k, v in agent.train_metrics.flush().items() if "/loss/" in k}
    assert losses and all(np.isfinite(v) for v in losses.values()), losses
    moved = [n for n, p in agent.named_parameters() if not torch.equal(p, before[n])]
    assert any(n.startswith("encoder.") for n in moved) and any("actor" in n for n in moved)
