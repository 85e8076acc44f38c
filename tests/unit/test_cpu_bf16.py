"""phbench.cpu_bf16: emulated bf16 kernels round where bf16 kernels round and accumulate in fp32.

References are fp64 computations on the bf16-rounded operands, rounded to bf16: what a bf16
kernel with fp32 accumulation returns up to the order of its sums. Autocast runs as Lightning's
bf16-mixed runs it, without the cast cache (`bf16_autocast`). The update-level tests run in both
kernel modes in one process, whatever the CPU (`native` on an AVX2 core is torch's slow
fallback, affordable at the tiny model).
"""

from __future__ import annotations

import contextlib

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from phbench import cpu_bf16
from tests.helpers import make_agent, random_batch, without_trainer

BF16 = torch.bfloat16
MAC_OPS = {"mm", "addmm", "bmm", "baddbmm", "addbmm", "convolution", "convolution_backward"}


@contextlib.contextmanager
def kernels(mode: str):
    """Run the block with `mode` kernels, then restore this process's setting."""
    before = cpu_bf16.installed()
    cpu_bf16.configure(mode)
    try:
        yield
    finally:
        cpu_bf16.install() if before else cpu_bf16.uninstall()


def bf16_autocast(dtype: torch.dtype = BF16):
    """CPU autocast as Lightning's precision plugin enters it (cache_enabled=False)."""
    return torch.autocast("cpu", dtype=dtype, cache_enabled=False)


def bf16_round(t: torch.Tensor) -> torch.Tensor:
    return t.to(BF16).double()


def ulps(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """|a - b| in units of b's bf16 spacing (8 significant bits)."""
    spacing = torch.exp2(torch.floor(torch.log2(b.abs().clamp_min(1e-30))) - 7)
    return (a.double() - b.double()).abs() / spacing


class MacDtypes(TorchDispatchMode):
    """Records the floating dtypes of the tensors each multiply-accumulate kernel receives."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: dict[str, set[torch.dtype]] = {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.overloadpacket.__name__
        if name in MAC_OPS:
            dtypes = {
                a.dtype for a in args if isinstance(a, torch.Tensor) and a.is_floating_point()
            }
            self.seen.setdefault(name, set()).update(dtypes)
        return func(*args, **(kwargs or {}))


def test_linear_rounds_operands_and_result_and_accumulates_in_fp32() -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(64, 300, generator=g, requires_grad=True)
    w = torch.randn(40, 300, generator=g, requires_grad=True)
    b = torch.randn(40, generator=g)
    with kernels("emulated"), bf16_autocast():
        y = torch.nn.functional.linear(x, w, b)
    assert y.dtype == BF16
    reference = (bf16_round(x) @ bf16_round(w).T + bf16_round(b)).to(BF16).double()
    assert ulps(y, reference).max() <= 1  # one rounding of an fp32 sum, not bf16 partial sums
    out_grad = torch.randn(64, 40, generator=g)
    y.backward(out_grad)
    grad_y = bf16_round(out_grad)  # the incoming gradient is rounded as a bf16 output's is
    assert ulps(x.grad, (grad_y @ bf16_round(w)).to(BF16).double()).max() <= 1
    assert ulps(w.grad, (grad_y.T @ bf16_round(x)).to(BF16).double()).max() <= 1


def test_convolution_weight_gradient_sums_in_fp32() -> None:
    """A weight gradient sums over batch and positions: 4096 * 31 * 31 terms here."""
    g = torch.Generator().manual_seed(1)
    x = torch.randn(64, 3, 64, 64, generator=g, requires_grad=True)
    conv = torch.nn.Conv2d(3, 8, 4, stride=2, padding=1)
    with kernels("emulated"), bf16_autocast():
        y = conv(x)
    y.backward(torch.ones_like(y))
    xd = bf16_round(x.detach()).requires_grad_()
    wd = bf16_round(conv.weight.detach()).requires_grad_()
    torch.conv2d(xd, wd, None, 2, 1).sum().backward()
    assert y.dtype == BF16
    assert ulps(conv.weight.grad, wd.grad.to(BF16).double()).max() <= 1
    assert ulps(x.grad, xd.grad.to(BF16).double()).max() <= 1


def test_a_weights_uses_are_rounded_each_and_summed_in_fp32_as_under_lightning() -> None:
    """A GRU-like weight used at 24 steps: without autocast's cast cache (Lightning's setting)
    each use casts it anew, so its gradient is the fp32 sum of the per-use bf16 gradients, the
    same under native and emulated kernels."""
    g = torch.Generator().manual_seed(3)
    w = torch.randn(32, 32, generator=g, requires_grad=True)
    xs = [torch.randn(8, 32, generator=g) for _ in range(24)]
    grads = {}
    for mode in ("native", "emulated"):
        w.grad = None
        with kernels(mode), bf16_autocast():
            total = sum(torch.nn.functional.linear(x, w).float().sum() for x in xs)
        total.backward()
        grads[mode] = w.grad.clone()
    per_use = [(torch.ones(8, 32).T.double() @ bf16_round(x)).to(BF16) for x in xs]
    in_fp32 = per_use[-1].float()
    for grad in per_use[-2::-1]:  # backward meets the last use first
        in_fp32 = in_fp32 + grad.float()
    assert torch.equal(grads["native"], grads["emulated"])
    assert torch.equal(grads["emulated"], in_fp32)


def test_fp64_operands_are_left_as_autocast_leaves_them() -> None:
    x = torch.randn(5, 7, dtype=torch.float64)
    with kernels("emulated"), bf16_autocast():
        y = x @ x.T
    assert y.dtype == torch.float64 and torch.equal(y, x @ x.T)


def test_fp16_autocast_keeps_torchs_own_casts() -> None:
    """The replaced kernels serve every CPU autocast dtype: at fp16 they are torch's."""
    g = torch.Generator().manual_seed(2)
    x, w = torch.randn(6, 9, generator=g), torch.randn(4, 9, generator=g)
    results = {}
    for mode in ("native", "emulated"):
        with kernels(mode), bf16_autocast(torch.float16):
            results[mode] = torch.nn.functional.linear(x, w)
    assert results["emulated"].dtype == torch.float16
    assert torch.equal(results["emulated"], results["native"])


def test_every_replaced_op_is_one_that_cpu_autocast_lowers() -> None:
    """Checked against torch's own kernels (with ours installed the check would see ours), by
    what they do: bf16 operands reach the op's kernel."""
    a, b = torch.randn(2, 3, 3), torch.randn(2, 3, 3)
    with kernels("native"):
        for name in cpu_bf16.LOWER_PRECISION_OPS:
            assert torch._C._dispatch_has_kernel_for_dispatch_key(f"aten::{name}", "AutocastCPU")
        with bf16_autocast():
            assert (
                torch.bmm(a, b).dtype == BF16 and torch.nn.functional.linear(a, b[0]).dtype == BF16
            )


@pytest.mark.parametrize("method", ["r2dreamer", "dreamerv3", "ph_dreamer"])
def test_no_bf16_multiply_accumulate_runs_in_an_emulated_update(method, walker_info) -> None:
    """Every matmul and convolution of an update, forward and backward, gets fp32 operands; the
    same update with native kernels gives them bf16 (so the recorder sees what it claims)."""
    seen = {}
    for mode in ("native", "emulated"):
        agent = without_trainer(make_agent(method, walker_info))
        batch = random_batch(agent, walker_info)
        with kernels(mode), bf16_autocast(), MacDtypes() as recorder:
            agent.training_step(batch, 0)
        seen[mode] = recorder.seen
    assert {"convolution", "convolution_backward", "addmm", "mm"} <= set(seen["emulated"])
    assert all(BF16 not in dtypes for dtypes in seen["emulated"].values()), seen["emulated"]
    assert BF16 in seen["native"]["convolution"] and BF16 in seen["native"]["addmm"]


def test_an_update_matches_the_native_kernels_within_bf16_rounding(walker_info) -> None:
    metrics, params = {}, {}
    for mode in ("native", "emulated"):
        agent = without_trainer(make_agent("r2dreamer", walker_info))
        batch = random_batch(agent, walker_info)
        with kernels(mode), bf16_autocast():
            agent.training_step(batch, 0)
        metrics[mode] = agent.train_metrics.flush()
        params[mode] = torch.cat([p.detach().flatten() for p in agent.parameters()])
    losses = [k for k in metrics["native"] if "/loss/" in k]
    assert losses
    for key in losses:
        assert metrics["emulated"][key] == pytest.approx(metrics["native"][key], rel=2e-3, abs=1e-5)
    step = (params["emulated"] - params["native"]).abs().max()
    assert step < 1e-5  # after one LaProp step of lr 4e-5: the same update direction


def test_install_and_uninstall_switch_the_kernels() -> None:
    a = torch.randn(8, 8)
    for mode, dtype in (("native", BF16), ("emulated", torch.float32), ("native", BF16)):
        cpu_bf16.configure(mode)
        with bf16_autocast(), MacDtypes() as recorder:
            a @ a
        assert recorder.seen["mm"] == {dtype}
    cpu_bf16.configure("auto")  # this process's setting (tests/conftest.py)


def test_auto_emulates_exactly_where_onednn_has_no_bf16_kernels(tmp_path) -> None:
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu avx2 fma\n\n")
    assert cpu_bf16.cpu_model(cpuinfo) == "AMD EPYC"
    assert cpu_bf16.cpu_model(tmp_path / "absent") is None
    native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    assert cpu_bf16.resolve("auto") == ("native" if native else "emulated")
    assert cpu_bf16.resolve("native") == "native" and cpu_bf16.resolve("emulated") == "emulated"
    with pytest.raises(ValueError, match="choose one of auto, native, emulated"):
        cpu_bf16.resolve("fp8")


def test_the_train_command_refuses_compile_with_emulated_kernels() -> None:
    from phbench.validate import emulated_bf16_conflict
    from tests.helpers import compose_config

    base = ("precision=bf16-mixed", "device=cpu", "compile=true")
    assert "compile=true with emulated CPU bf16 kernels" in emulated_bf16_conflict(
        compose_config(*base, "cpu_bf16=emulated")
    )
    assert emulated_bf16_conflict(compose_config(*base, "cpu_bf16=native")) is None
    assert emulated_bf16_conflict(compose_config(*base[:2], "cpu_bf16=emulated")) is None
