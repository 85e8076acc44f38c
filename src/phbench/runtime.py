"""How a training process runs on its hardware: nothing here changes what is computed.

`retain_freed_memory`: glibc's malloc hands every block above a threshold (128 KiB at start,
raised dynamically up to 32 MiB) to the kernel with mmap and gives it back with munmap on free,
so each of an update's large activations and gradients is freshly page-faulted, zero-filled by
the kernel, every update. Keeping freed memory in the heap instead made one R2-Dreamer update
(`cpu` model, 16x16, bf16, one thread) ~15% faster on a shared 2-core host (the same code
with and without the setting, alternating in one process).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

_M_TRIM_THRESHOLD = -1  # mallopt parameters of glibc's malloc.h
_M_MMAP_THRESHOLD = -3
_HEAP_ONLY_BELOW = 1 << 30  # bytes: blocks smaller than this come from the heap
_TRIM_ABOVE = 2**31 - 1  # bytes of free heap top kept before any is given back to the kernel


@functools.cache
def retain_freed_memory() -> bool:
    """Serve allocations below 1 GiB from the heap and keep freed heap memory (glibc only).

    Returns whether the setting took effect (False on a C library without glibc's mallopt).
    Resident memory then stays near the process's peak instead of shrinking between updates.
    Done once per process.
    """
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    return bool(mallopt(_M_MMAP_THRESHOLD, _HEAP_ONLY_BELOW)) and bool(
        mallopt(_M_TRIM_THRESHOLD, _TRIM_ABOVE)
    )
