"""bf16 autocast on CPUs without bf16 kernels: the same rounding points, fp32 kernels.

Under `torch.autocast("cpu", dtype=torch.bfloat16)` (Lightning's `bf16-mixed`), matmuls and
convolutions take bf16 operands and return bf16. Where oneDNN has bf16 kernels for the CPU
(AVX512 and newer x86, Arm with BF16), they multiply the bf16 operands and accumulate in fp32.
Where it has none (an AVX2-only x86 core), torch falls back to generic kernels that are both slow
and less exact (docs/protocol.md §1 gives the measurements).

`install()` replaces autocast's CPU kernel of the linear, matmul and convolution ops
(`LOWER_PRECISION_OPS`) by one that rounds the floating inputs to bf16, runs the fp32 kernel, and
rounds the result to bf16: the operands and result of a bf16 kernel with fp32 accumulation.
Autograd records the casts, so the backward pass rounds the incoming gradient and the input and
weight gradients to bf16 at the same points as a bf16 kernel's backward. Each use of a weight
casts it anew, as autocast does with `cache_enabled=False`, Lightning's setting: the uses'
gradients are then summed in fp32 under both kernels. In eager mode only the order of the fp32
sums differs from a native kernel's. Not covered: autocast's other lower-precision ops
(attention, prelu, RNN layers; none in phbench's models), autocast with its cast cache on
(torch shares one cast per region, these kernels do not), and compiled code (Inductor fuses the
round trips away; `phbench-train` refuses compile=true with emulated kernels).

`resolve(mode)` picks native or emulated kernels for the `cpu_bf16` config key: `auto` emulates
exactly where torch reports no oneDNN bf16 support (`torch.ops.mkldnn._is_mkldnn_bf16_supported`).
"""

from __future__ import annotations

import functools
import warnings
from pathlib import Path

import torch

MODES = ("auto", "native", "emulated")

# Autocast's CPU ops of the lower-precision policy (aten/src/ATen/autocast_mode.cpp) that do
# multiply-accumulate work; `install` checks that autocast still registers each one.
LOWER_PRECISION_OPS = (
    "conv1d",
    "conv1d.padding",
    "conv2d",
    "conv2d.padding",
    "conv3d",
    "conv3d.padding",
    "conv_transpose1d",
    "conv_transpose2d.input",
    "conv_transpose3d.input",
    "linear",
    "matmul",
    "mm",
    "bmm",
    "addmm",
    "baddbmm",
    "addbmm",
)

_ROUNDED = (torch.float32, torch.float16, torch.bfloat16)  # autocast leaves fp64 alone
_AUTOCAST_CPU = torch._C.DispatchKeySet(torch._C.DispatchKey.AutocastCPU)
_library: torch.library.Library | None = None


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str | None:
    """The processor's name, e.g. 'AMD EPYC', or None where /proc/cpuinfo does not say."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name":
            return value.strip()
    return None


@functools.cache
def has_native_bf16() -> bool:
    """Whether torch's oneDNN has bf16 kernels for this CPU."""
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def resolve(mode: str) -> str:
    """'native' or 'emulated' for a `cpu_bf16` setting (one of MODES)."""
    if mode not in MODES:
        raise ValueError(f"cpu_bf16={mode!r}: choose one of {', '.join(MODES)}")
    if mode == "auto":
        return "native" if has_native_bf16() else "emulated"
    return mode


def _eligible(value) -> bool:
    """Whether autocast casts this argument (floating tensors other than fp64)."""
    return isinstance(value, torch.Tensor) and value.dtype in _ROUNDED


def _emulated(op):
    """Autocast's CPU kernel of `op`: at bf16, bf16 rounding around the fp32 kernel; at another
    autocast dtype (fp16), what torch's own kernel does without its cast cache: a cast of the
    inputs to that dtype."""

    def kernel(*args, **kwargs):
        dtype = torch.get_autocast_dtype("cpu")
        emulate = dtype == torch.bfloat16
        eligible = any(map(_eligible, args))

        def prepare(value):
            if not eligible or not _eligible(value):
                return value
            return value.to(dtype).float() if emulate else value.to(dtype)

        with torch._C._ExcludeDispatchKeyGuard(_AUTOCAST_CPU):
            out = op(*map(prepare, args), **{k: prepare(v) for k, v in kwargs.items()})
        return out.to(dtype) if emulate and eligible else out

    return kernel


def installed() -> bool:
    return _library is not None


def install() -> None:
    """Route CPU bf16 autocast's matmuls and convolutions through fp32 kernels (process-wide,
    idempotent; `uninstall` restores torch's own kernels)."""
    global _library
    if _library is not None:
        return
    library = torch.library.Library("aten", "IMPL")
    with warnings.catch_warnings():  # "Overriding a previously registered kernel": intended
        warnings.simplefilter("ignore", UserWarning)
        for name in LOWER_PRECISION_OPS:
            base, _, overload = name.partition(".")
            if not torch._C._dispatch_has_kernel_for_dispatch_key(f"aten::{name}", "AutocastCPU"):
                raise RuntimeError(f"torch's CPU autocast no longer lowers aten::{name}")
            op = getattr(getattr(torch.ops.aten, base), overload or "default")
            library.impl(name, _emulated(op), "AutocastCPU")
    _library = library


def uninstall() -> None:
    global _library
    if _library is not None:
        _library._destroy()
        _library = None


def configure(mode: str) -> str:
    """Install or uninstall the emulation for a `cpu_bf16` setting; return what is in use."""
    kernels = resolve(mode)
    install() if kernels == "emulated" else uninstall()
    return kernels
