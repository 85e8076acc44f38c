"""`compile=true` (phbench.compiled): the compiled update computes what the eager one does.

One update of a tiny R2-Dreamer agent (horizon 2, batch 2x8, fp32 on CPU) eagerly and with the
losses-and-gradients compiled: the same losses, the same gradient of every parameter (to fp32
rounding of fused kernels) and the same random numbers drawn. One method only: the compiled
function is the shared agent's `update_losses`, the same code for every method. Compiling it
took 15 minutes on a 2-core CPU shared with two training runs, more than the whole suite may
take, so the test runs only with PHBENCH_COMPILE_TESTS=1 (and on a CUDA host, `make gpu-check`
compiles every method).
"""

from __future__ import annotations

import os

import pytest
import torch

from phbench.build import instantiate_agent
from phbench.compiled import compile_update
from tests.helpers import compose_config, sequence_batch, without_trainer


def one_update(compiled: bool):
    cfg = compose_config("method=r2dreamer", "model=tiny", "model.behavior.horizon=2")
    torch.manual_seed(0)
    agent = without_trainer(instantiate_agent(cfg, (3, 64, 64), 6, budget_frames=0))
    if compiled:
        compile_update(agent, "cpu")
    batch = sequence_batch(agent, B=2, T=8)
    torch.manual_seed(1)
    agent.training_step(batch, 0)
    logged = agent.train_metrics.flush()
    grads = {n: p.grad.clone() for n, p in agent.named_parameters() if p.grad is not None}
    return logged, grads, float(torch.rand(()))


@pytest.mark.slow
@pytest.mark.skipif(
    os.environ.get("PHBENCH_COMPILE_TESTS") != "1", reason="minutes of compilation on CPU"
)
def test_compiled_update_equals_eager() -> None:
    eager, eager_grads, eager_rng = one_update(compiled=False)
    compiled, compiled_grads, compiled_rng = one_update(compiled=True)
    assert compiled_rng == eager_rng  # the same random numbers were drawn
    assert sorted(compiled) == sorted(eager)
    for name, value in eager.items():
        assert abs(compiled[name] - value) <= 1e-4 * abs(value) + 1e-6, (
            name,
            compiled[name],
            value,
        )
    assert sorted(compiled_grads) == sorted(eager_grads)
    for name, grad in eager_grads.items():
        torch.testing.assert_close(compiled_grads[name], grad, rtol=1e-3, atol=1e-6, msg=name)
