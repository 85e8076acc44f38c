"""fp16 AMP (precision=16-mixed): an update whose gradients overflow is skipped on the device
(LaProp takes the loss scaler's overflow flag) and counted (train/opt/fp16_skipped, LaProp's
warm-up), only a run of `MAX_FP16_SKIPS_IN_A_ROW` such updates stops training, and an update
reads nothing on the host. On CPU Lightning's 16-mixed plugin has no scaler, so the tests give
it torch's CPU GradScaler: the same autocast and scaler code path a CUDA run takes."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from lightning.pytorch.plugins.precision import MixedPrecision

from phbench.agent import NonFiniteLossError
from tests.helpers import HostReads, make_agent, random_batch


class Record(L.Callback):
    """Per update: the scaler's scale, LaProp's counters, the parameters, the logged flag, and
    the host reads made inside `training_step`."""

    def __init__(self) -> None:
        self.rows: list[dict] = []

    def on_train_start(self, trainer, agent) -> None:
        step = agent.training_step

        def counted(*args, **kwargs):
            with HostReads() as reads:
                out = step(*args, **kwargs)
            self.rows[-1]["reads"] = dict(reads)
            return out

        agent.training_step = counted

    def snapshot(self, trainer, agent) -> dict:
        group = agent.optimizers().optimizer.param_groups[0]
        return {
            "scale": trainer.precision_plugin.scaler.get_scale(),
            "step": float(group["step"]),
            "skipped": float(group.get("skipped", 0)),
            "lr": float(type(agent.optimizers().optimizer).scheduled_lr(group)),
            "params": torch.cat([p.detach().flatten() for p in group["params"]]).clone(),
        }

    def on_train_batch_start(self, trainer, agent, batch, batch_idx) -> None:
        self.rows.append({"before": self.snapshot(trainer, agent)})

    def on_train_batch_end(self, trainer, agent, outputs, batch, batch_idx) -> None:
        self.rows[-1]["after"] = self.snapshot(trainer, agent)
        self.rows[-1]["flag"] = agent.flush_train_metrics(batch_idx)["train/opt/fp16_skipped"]


BACKOFF = 2.0**-35  # one skip takes a scale of 2^40 (fp16 gradients overflow) to 32 (they don't)


def fit_fp16(agent, batch, steps: int, init_scale: float, callbacks=()) -> None:
    scaler = torch.amp.GradScaler(
        "cpu", init_scale=init_scale, backoff_factor=BACKOFF, growth_interval=10**6
    )
    trainer = L.Trainer(
        max_steps=steps,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        plugins=[MixedPrecision("16-mixed", "cpu", scaler=scaler)],
        callbacks=list(callbacks),
    )
    loader = torch.utils.data.DataLoader([batch] * steps, batch_size=None)
    trainer.fit(agent, train_dataloaders=loader)


def test_overflowing_updates_are_skipped_counted_and_warm_up_advances(walker_info) -> None:
    agent = make_agent("r2dreamer", walker_info, "optim.warmup=1000")
    record = Record()
    batch = random_batch(agent, walker_info, B=2, T=8)
    fit_fp16(agent, batch, steps=3, init_scale=2.0**40, callbacks=[record])
    skipped = [row["flag"] == 1.0 for row in record.rows]
    assert skipped == [True, False, False]
    assert [row["reads"] for row in record.rows] == [{}, {}, {}]  # never waits for the device
    for row, was_skipped in zip(record.rows, skipped, strict=True):
        before, after = row["before"], row["after"]
        if was_skipped:  # the scaler backed off, nothing moved, the warm-up counted it
            assert after["scale"] == before["scale"] * BACKOFF
            assert torch.equal(after["params"], before["params"])
            assert (after["step"], after["skipped"]) == (before["step"], before["skipped"] + 1)
        else:
            assert after["scale"] == before["scale"]
            assert not torch.equal(after["params"], before["params"])
            assert (after["step"], after["skipped"]) == (before["step"] + 1, before["skipped"])
        # lr_n = lr * (n + 1) / warmup with n = every update so far, skipped or not
        updates = after["step"] + after["skipped"]
        assert after["lr"] == pytest.approx(agent.optim_cfg.lr * (updates + 1) / 1000)


def test_too_many_skips_in_a_row_stop_the_run(walker_info) -> None:
    agent = make_agent("r2dreamer", walker_info)
    agent.MAX_FP16_SKIPS_IN_A_ROW = 2
    record = Record()
    batch = random_batch(agent, walker_info, B=2, T=8)
    with pytest.raises(NonFiniteLossError, match="2 fp16 updates in a row"):
        fit_fp16(agent, batch, 10, init_scale=2.0**120, callbacks=[record])  # 2^85 overflows too
    assert len(record.rows) == 2  # the second skip in a row raised


def test_a_non_finite_loss_is_a_skipped_update_not_an_error(walker_info) -> None:
    """Under fp16 a NaN reward (a NaN loss) skips the update like an overflow: nothing moves,
    it is counted, and reading the metrics does not stop the run."""
    agent = make_agent("r2dreamer", walker_info)
    record = Record()
    batch = random_batch(agent, walker_info, B=2, T=8)
    batch.reward[0, 3] = float("nan")
    fit_fp16(agent, batch, steps=2, init_scale=2.0**8, callbacks=[record])
    for row in record.rows:
        assert row["flag"] == 1.0 and row["reads"] == {}
        assert torch.equal(row["after"]["params"], row["before"]["params"])
        assert row["after"]["skipped"] == row["before"]["skipped"] + 1
