"""bf16 autocast on CPUs without bf16 arithmetic: the same rounding points, fp32 kernels.

Under `torch.autocast("cpu", dtype=torch.bfloat16)` (Lightning's `bf16-mixed`), matmuls and
convolutions take bf16 operands and return bf16. On a CPU with bf16 instructions (AVX512-BF16,
AMX, Arm BF16) oneDNN's kernels multiply the bf16 operands and accumulate in fp32. On one
without them (an AVX2-only x86 core), torch falls back to generic kernels that are both slow
and less exact. Measured on a 2-core AMD EPYC (AVX2, one thread): one R2-Dreamer update at the
cpu model, 16x16, took 11.8 s in bf16 against 0.89 s in fp32, 80% of it in
`_slow_conv2d_forward/backward`; and the weight gradient of one 4x4 stride-2 convolution over
256 64x64 images was 25x further from an fp64 reference (computed on the same bf16 operands)
than fp32 accumulation's.

`install()` replaces autocast's CPU kernel of each such op (`LOWER_PRECISION_OPS`) by one that
rounds the floating inputs to bf16, runs the fp32 kernel, and rounds the result to bf16: the
operands and result of a bf16 kernel with fp32 accumulation. Autograd records the casts, so the
backward pass rounds the incoming gradient and the input gradients to bf16 at the same points as
a bf16 kernel's backward. A parameter is cast to bf16 once and the cast shared by all its uses,
as autocast's cache does, so its uses' gradients are summed in bf16 before the cast back to fp32,
as under the native kernels. Only the order of the fp32 sums can differ from a native kernel's.

`resolve(mode)` picks native or emulated kernels for the `cpu_bf16` config key: `auto` emulates
exactly when `/proc/cpuinfo` lists no bf16 instructions.
"""

from __future__ import annotations

import functools
import warnings
import weakref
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

# x86 flags of bf16 multiply instructions, and Arm's (Linux names, /proc/cpuinfo).
_BF16_FLAGS = {"avx512_bf16", "amx_bf16", "bf16"}
_ROUNDED = (torch.float32, torch.float16, torch.bfloat16)  # autocast leaves fp64 alone
_PLAIN = (torch.Tensor, torch.nn.Parameter)  # not tensor subclasses (fake tensors of a trace)
_AUTOCAST_CPU = torch._C.DispatchKeySet(torch._C.DispatchKey.AutocastCPU)
_library: torch.library.Library | None = None
# id(weight) -> (weakref, (version, grad mode, inference mode), bf16 copy): autocast's own cache
# of the bf16 casts of leaf tensors that require grad (the parameters).
_weights: dict[int, tuple] = {}


def _cpuinfo_field(names: tuple[str, ...], cpuinfo: Path) -> str | None:
    """The first processor's value of the first of `names` in /proc/cpuinfo (None off Linux)."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in names:
            return value.strip()
    return None


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str] | None:
    """The first processor's feature flags (x86 `flags`, Arm `Features`), or None."""
    flags = _cpuinfo_field(("flags", "Features"), cpuinfo)
    return None if flags is None else set(flags.split())


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str | None:
    """The processor's name, e.g. 'AMD EPYC', or None where /proc/cpuinfo does not say."""
    return _cpuinfo_field(("model name",), cpuinfo)


@functools.cache
def has_native_bf16() -> bool:
    """Whether this CPU multiplies bf16 in hardware; True where it cannot be told."""
    flags = cpu_flags()
    return flags is None or bool(flags & _BF16_FLAGS)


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


def _bf16_weight(weight: torch.Tensor) -> torch.Tensor:
    """The bf16 cast of a parameter, made once per value, as autocast's cache makes it: every use
    in an update then shares one cast, so autograd sums the uses' gradients in bf16 there, as it
    does under torch's bf16 kernels."""
    key = (weight._version, torch.is_grad_enabled(), torch.is_inference_mode_enabled())
    entry = _weights.get(id(weight))
    if entry is None or entry[0]() is not weight:
        weakref.finalize(weight, _weights.pop, id(weight), None)
    elif entry[1] == key:
        return entry[2]
    cast = weight.to(torch.bfloat16)
    _weights[id(weight)] = (weakref.ref(weight), key, cast)
    return cast


def _to_bf16(value: torch.Tensor) -> torch.Tensor:
    cacheable = value.is_leaf and value.requires_grad and torch.is_autocast_cache_enabled()
    if cacheable and not torch.compiler.is_compiling() and type(value) in _PLAIN:
        return _bf16_weight(value)
    return value.to(torch.bfloat16)


def _emulated(op):
    """Autocast's CPU kernel of `op`: at bf16, bf16 rounding around the fp32 kernel; at another
    autocast dtype (fp16), what torch's own kernel does, a cast of the inputs to that dtype."""

    def kernel(*args, **kwargs):
        dtype = torch.get_autocast_dtype("cpu")
        emulate = dtype == torch.bfloat16
        eligible = any(map(_eligible, args))

        def prepare(value):
            if not eligible or not _eligible(value):
                return value
            return _to_bf16(value).float() if emulate else value.to(dtype)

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
    _weights.clear()


def configure(mode: str) -> str:
    """Install or uninstall the emulation for a `cpu_bf16` setting; return what is in use."""
    kernels = resolve(mode)
    install() if kernels == "emulated" else uninstall()
    return kernels
