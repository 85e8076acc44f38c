"""An update reads no tensor on the host, so on CUDA it never waits for the device.

Every Python-level read of a tensor's value (`item`, `tolist`, `bool`, `int`, `float`, `.cpu()`,
`.numpy()`) during one `training_step` is counted, for every method and both PH-Dreamer stages
(the constrained stage 2 with the gradient split, after calibration). Metrics are summed on the
device (`phbench.loggers.MetricMeans`) and read once per row; counters and flags an update
branches on are mirrored on the host (`phbench.host_mirror`). On CPU the train command keeps one
read per update, the loss's finiteness check, which costs nothing there.
"""

from __future__ import annotations

import math

import pytest
import torch

from phbench.agent import NonFiniteLossError
from phbench.loggers import MetricMeans
from tests.helpers import METHODS, HostReads, make_agent, random_batch, without_trainer


def agent_in_stage(method: str, env, stage: int):
    agent = without_trainer(make_agent(method, env))
    agent.budget_frames = 10_000
    agent.set_env_frames(1_000 if stage == 1 else 9_000)
    agent.check_finite_every_update = False
    batch = random_batch(agent, env)
    agent.training_step(batch, 0)  # first update: lazy state, PH's first calibration step
    if stage == 2 and getattr(agent, "dual", None) is not None:
        agent.dual.end_calibration()
        agent.dual.set_mirrored("updates", agent.GRADIENT_SPLIT_EVERY)  # a gradient-split update
    agent.train_metrics.flush()  # the rows below then hold the counted update only
    return agent, batch


CASES = [(m, 1) for m in METHODS] + [(m, 2) for m in METHODS if m.startswith("ph_dreamer")]


@pytest.mark.parametrize(("method", "stage"), CASES, ids=[f"{m}-stage{s}" for m, s in CASES])
def test_an_update_makes_no_host_read(method: str, stage: int, walker_info) -> None:
    agent, batch = agent_in_stage(method, walker_info, stage)
    with HostReads() as reads:
        agent.training_step(batch, 1)
    assert dict(reads) == {}
    if stage == 2 and method != "ph_dreamer_wo_explicit":  # the constrained path really ran
        logged = agent.train_metrics.flush()
        assert logged["train/constraints/calibrating"] == 0.0
        assert "train/constraints/grad_cosine" in logged


def test_the_counter_sees_the_per_update_finite_check(walker_info) -> None:
    """With the check on (the train command's CPU setting) an update reads exactly once."""
    agent, batch = agent_in_stage("r2dreamer", walker_info, 1)
    agent.check_finite_every_update = True
    with HostReads() as reads:
        agent.training_step(batch, 1)
    assert dict(reads) == {"__bool__": 1}


def test_an_unchecked_non_finite_loss_is_raised_when_the_metrics_are_read(walker_info) -> None:
    agent, batch = agent_in_stage("r2dreamer", walker_info, 1)
    batch.reward[0, 3] = float("nan")
    agent.training_step(batch, 1)  # no read, so no error yet
    with pytest.raises(NonFiniteLossError, match="not undone") as error:
        agent.flush_train_metrics(step=1)
    assert not error.value.state_restored  # the loop then keeps the last checkpoint as it is


def test_metric_means_average_each_key_over_the_updates_that_logged_it() -> None:
    means = MetricMeans()
    means.add({"a": torch.tensor(1.0), "b": 2.0, "c": torch.tensor(4, dtype=torch.long)})
    means.end_update()
    means.add({"a": torch.tensor(3.0, dtype=torch.bfloat16)})
    means.end_update()
    assert means.updates == 2
    assert means.flush() == {"a": 2.0, "b": 2.0, "c": 4.0}
    assert means.updates == 0 and means.flush() == {}  # a new interval


def test_metric_means_read_each_device_once() -> None:
    means = MetricMeans()
    for value in range(5):
        means.add({f"m{i}": torch.tensor(float(value + i)) for i in range(20)})
        means.end_update()
    with HostReads() as reads:
        out = means.flush()
    assert reads["cpu"] == 1 and reads["tolist"] == 1 and sum(reads.values()) == 2
    assert all(math.isclose(out[f"m{i}"], 2.0 + i) for i in range(20))
