"""phbench.runtime: the allocator setting phbench-train applies keeps freed memory for reuse."""

from __future__ import annotations

import ctypes
import ctypes.util
import resource

from phbench.runtime import retain_freed_memory

SIZE = 64 << 20  # bytes: above glibc's largest dynamic mmap threshold (32 MiB)


def page_faults_of_reuse(libc) -> int:
    """Minor page faults of three malloc/fill/free rounds of a 64 MiB block, after a first."""
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]

    def cycle() -> None:
        block = libc.malloc(SIZE)
        ctypes.memset(block, 1, SIZE)
        libc.free(block)

    cycle()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(3):
        cycle()
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def test_freed_blocks_are_reused_without_page_faults() -> None:
    assert retain_freed_memory()  # glibc: the setting takes effect
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    # Without the setting each round maps the block anew: SIZE / 4 KiB = 16384 faults a round.
    assert page_faults_of_reuse(libc) < 0.01 * 3 * SIZE / 4096
