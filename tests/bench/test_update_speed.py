"""Update-step time per method (pytest-benchmark): `make bench`.

Sizes: `tiny` (batch 4x16), `cpu` (the cpu budget's model: deter 256, hidden 64, units 64, CNN
depth 8, batch 16x16) and `small` (deter 512, hidden 128, units 128, CNN depth 8, batch 16x64);
fp32 and CPU bf16 autocast (on a CPU without bf16 instructions, bf16 rounding around fp32
kernels, `phbench.cpu_bf16`, as a training run with `cpu_bf16=auto` has). PH-Dreamer is timed
in stage 1 and stage 2. Compare methods by the ratio of medians within one run (e.g. ph_dreamer /
r2dreamer), not by bare seconds.
`test_lightning_overhead` times the same update through a real Trainer loop.
"""

from __future__ import annotations

import math
import time

import lightning as L
import pytest
import torch

from phbench import cpu_bf16
from phbench.nets.layers import compile_channel_norms
from tests.helpers import METHODS, fit_on_batch, make_agent, random_batch

SIZES = {"tiny": (4, 16), "cpu": (16, 16), "small": (16, 64)}
PRECISIONS = {"fp32": "32", "bf16": "bf16-mixed"}


class BenchmarkInsideFit(L.Callback):
    """Times `training_step` inside a real `Trainer.fit`, so LightningOptimizer, manual_backward,
    logging and the precision plugin's autocast are all included; the first batches warm up."""

    def __init__(self, benchmark, rounds: int) -> None:
        self.benchmark, self.rounds = benchmark, rounds

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if batch_idx == 1:  # after one warm-up update
            step = trainer.strategy.training_step
            self.benchmark.pedantic(step, args=(batch, batch_idx), rounds=self.rounds, iterations=1)


def fit_and_benchmark(benchmark, agent, batch, precision: str, rounds: int, callbacks=()) -> None:
    """Time the update inside a real fit, and check that what was timed is a real update:
    finite losses, and every trainable parameter group moved (also under --benchmark-disable,
    where this is a test of each method, size and precision)."""
    callbacks = [BenchmarkInsideFit(benchmark, rounds), *callbacks]
    before = {n: p.detach().clone() for n, p in agent.named_parameters() if p.requires_grad}
    fit_on_batch(agent, batch, steps=3, callbacks=callbacks, precision=precision)
    losses = {k: v for k, v in agent.train_metrics.flush().items() if "/loss/" in k}
    assert losses and all(math.isfinite(v) for v in losses.values()), losses
    moved = {
        n.split(".")[0]
        for n, p in agent.named_parameters()
        if n in before and not torch.equal(p, before[n])
    }
    # PH-Dreamer's stage 2 trains the actor-critic only.
    trained = {"behavior"} if agent.world_model_frozen() else {"encoder", "dynamics", "behavior"}
    assert trained <= moved, sorted(moved)


def stage_setup(agent, stage: int) -> None:
    """Put the agent's env-frame clock inside the requested stage (PH-Dreamer's two stages)."""
    agent.budget_frames = 10_000
    agent.set_env_frames(1_000 if stage == 1 else 9_000)


def case(method: str, size: str, precision: str, stage: int, compiled_norms: bool = False):
    suffix = "-compiled-norms" if compiled_norms else ""
    return pytest.param(
        method,
        size,
        precision,
        stage,
        compiled_norms,
        id=f"{method}-{size}-{precision}-stage{stage}{suffix}",
        marks=[pytest.mark.benchmark(group=f"update-{size}-{precision}")],
    )


# `compile_norms=true` (the cpu budget's setting) beside the eager rows of the same group, e.g.
# r2dreamer bf16 compiled / fp32 eager; cpu and small sizes only (compiling takes ~20 s per
# dtype). cpu-bf16-compiled-norms is the cpu budget's update exactly.
CASES = [
    case(method, size, precision, stage)
    for size in SIZES
    for precision in PRECISIONS
    for method in METHODS
    for stage in ((1, 2) if method.startswith("ph_dreamer") else (1,))
] + [
    case(method, size, precision, 1, compiled_norms=True)
    for size in ("cpu", "small")
    for precision in PRECISIONS
    for method in ("r2dreamer", "dreamerv3")
]


@pytest.mark.parametrize(("method", "size", "precision", "stage", "compiled_norms"), CASES)
def test_update_speed(
    benchmark, walker_info, method, size, precision, stage, compiled_norms
) -> None:
    if size != "tiny" and benchmark.disabled:
        pytest.skip(f"{size} size only when benchmarking (make bench); tiny covers the code path")
    agent = make_agent(method, walker_info, f"model={size}")
    if compiled_norms:
        compile_channel_norms(agent)
    stage_setup(agent, stage)
    B, T = SIZES[size]
    batch = random_batch(agent, walker_info, B, T)
    fit_and_benchmark(
        benchmark, agent, batch, PRECISIONS[precision], rounds=10 if size == "tiny" else 5
    )
    benchmark.extra_info.update(
        method=method, size=size, precision=precision, stage=stage, compiled_norms=compiled_norms
    )
    if precision == "bf16":  # which CPU kernels the bf16 rows timed (tests/conftest.py)
        benchmark.extra_info["bf16_kernels"] = "emulated" if cpu_bf16.installed() else "native"


@pytest.mark.benchmark(group="lightning-overhead")
def test_lightning_overhead(benchmark, walker_info) -> None:
    """Wall time per batch of the Trainer loop vs training_step alone (r2dreamer, tiny)."""
    agent = make_agent("r2dreamer", walker_info)
    batch = random_batch(agent, walker_info)
    per_batch: list[float] = []

    class BatchTimer(L.Callback):
        def on_train_batch_start(self, *args) -> None:
            self.start = time.perf_counter()

        def on_train_batch_end(self, *args) -> None:
            per_batch.append(time.perf_counter() - self.start)

    steps = 12
    trainer = fit_on_batch(agent, batch, steps, callbacks=[BatchTimer()])
    assert trainer.global_step == steps  # the manual LaProp steps are counted
    fit_and_benchmark(benchmark, make_agent("r2dreamer", walker_info), batch, "32", rounds=10)
    if not benchmark.disabled:
        loop = sorted(per_batch[2:])[len(per_batch[2:]) // 2]
        benchmark.extra_info["median_batch_in_loop_s"] = loop
        benchmark.extra_info["ratio_loop_to_training_step"] = loop / benchmark.stats.stats.median
