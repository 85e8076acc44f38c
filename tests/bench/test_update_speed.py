"""Update-step time per method (pytest-benchmark): `make bench`.

Sizes: `tiny` (batch 4x16) and `small` (deter 512, hidden 128, units 128, CNN depth 8, batch
16x64); fp32 and CPU bf16 autocast. PH-Dreamer is timed in stage 1 and stage 2. Compare methods
by the ratio of medians within one run (e.g. ph_dreamer / r2dreamer), not by bare seconds.
`test_lightning_overhead` times the same update through a real Trainer loop.
"""

from __future__ import annotations

import time

import lightning as L
import pytest
import torch

from tests.helpers import METHODS, make_agent, random_batch

SIZES = {"tiny": (4, 16), "small": (16, 64)}
PRECISIONS = {"fp32": "32", "bf16": "bf16-mixed"}


def bare_update(agent: L.LightningModule):
    """The agent's training_step with Lightning's plumbing replaced by direct calls."""
    optimizer = agent.configure_optimizers()
    agent.optimizers = lambda use_pl_optimizer=False: optimizer
    agent.manual_backward = lambda loss: loss.backward()
    agent.log_dict = lambda *args, **kwargs: None
    return agent.training_step


def stage_setup(agent, stage: int) -> None:
    """Put the agent's env-frame clock inside the requested stage (PH-Dreamer's two stages)."""
    agent.budget_frames = 10_000
    agent.env_frames.fill_(1_000 if stage == 1 else 9_000)


CASES = [
    pytest.param(method, size, precision, stage, id=f"{method}-{size}-{precision}-stage{stage}",
                 marks=[pytest.mark.benchmark(group=f"update-{size}-{precision}")])
    for size in SIZES for precision in PRECISIONS for method in METHODS
    for stage in ((1, 2) if method.startswith("ph_dreamer") else (1,))
]


@pytest.mark.parametrize(("method", "size", "precision", "stage"), CASES)
def test_update_speed(benchmark, walker_info, method, size, precision, stage) -> None:
    if size == "small" and benchmark.disabled:
        pytest.skip("small size only when benchmarking (make bench); tiny covers the code path")
    agent = make_agent(method, walker_info, f"model={size}", f"precision={PRECISIONS[precision]}")
    stage_setup(agent, stage)
    B, T = SIZES[size]
    batch = random_batch(agent, walker_info, B, T)
    step = bare_update(agent)
    step(batch, 0)  # warm-up: allocator, lazy init
    benchmark.pedantic(step, args=(batch, 0), rounds=5 if size == "small" else 10, iterations=1)
    benchmark.extra_info.update(method=method, size=size, precision=precision, stage=stage)


@pytest.mark.benchmark(group="lightning-overhead")
def test_lightning_overhead(benchmark, walker_info) -> None:
    """Per-update time of r2dreamer (tiny) inside Trainer.fit vs the bare step."""
    agent = make_agent("r2dreamer", walker_info)
    batch = random_batch(agent, walker_info)
    steps = 20
    timings: list[float] = []

    class Timer(L.Callback):
        def on_train_batch_start(self, *args):
            self.start = time.perf_counter()

        def on_train_batch_end(self, *args):
            timings.append(time.perf_counter() - self.start)

    trainer = L.Trainer(max_steps=steps, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False,
                        accelerator="cpu", callbacks=[Timer()])
    trainer.fit(agent, train_dataloaders=torch.utils.data.DataLoader([batch] * steps, batch_size=None))
    inside = sorted(timings[2:])[len(timings[2:]) // 2]
    bare = bare_update(make_agent("r2dreamer", walker_info))
    bare(batch, 0)
    benchmark.pedantic(bare, args=(batch, 0), rounds=10, iterations=1)
    if not benchmark.disabled:
        benchmark.extra_info["median_update_in_trainer_s"] = inside
        benchmark.extra_info["ratio_trainer_to_bare"] = inside / benchmark.stats.stats.median
