"""Keep freed memory in the process (glibc malloc), so CPU tensor ops stop paying for fresh pages.

On CPU, PyTorch allocates every op's output with malloc. glibc serves blocks above its mmap threshold (128 KiB at
start, raised dynamically up to 32 MiB) with a fresh mmap and returns them to the OS on free; freed memory at the
top of the heap is trimmed back to the OS too. The learner's activations are such blocks (an ensemble layer's
[10, 128, 128] float32 output is 640 KiB), so every op's output touched new pages: an out-of-place multiply cost
105 us where the same op in place cost 28 us (the kernel's own time). With the mmap and trim thresholds raised,
freed blocks are reused and one ensemble layer's LayerNorm + affine + tanh, forward and backward, ran 1.7x faster
(2.43 -> 1.41 ms; scripts/bench_learner.py with and without LEROBOT_DFX_MALLOC=0 measures the whole learner).

The price: freed memory stays in the process (up to the trim threshold at the top of the heap) instead of going
back to the OS at once. `LEROBOT_DFX_MALLOC=0` leaves glibc's defaults. The CLI and the benchmark scripts call
`keep_freed_memory()` at start; importing lerobot_dfx changes nothing (a host application keeps its allocator).
Other C libraries (musl, macOS) are left alone.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # mallopt parameters (malloc.h)
MMAP_THRESHOLD = 32 * 2**20  # glibc's largest allowed value on 64-bit: larger blocks are still mmapped
TRIM_THRESHOLD = 256 * 2**20  # free memory kept at the top of the heap before glibc trims it
ENV_SWITCH = "LEROBOT_DFX_MALLOC"


def keep_freed_memory() -> bool:
    """Raise glibc malloc's mmap and trim thresholds for this process. Returns whether both were set (False where
    the C library is not glibc or LEROBOT_DFX_MALLOC=0)."""
    if os.environ.get(ENV_SWITCH, "1") == "0":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc: nothing to tune
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
