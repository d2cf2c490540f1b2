"""The process's memory allocator, tuned for a streaming loop.

Every frame allocates and frees the same frame-sized buffers (a 640×480 float image is 1.2 MB, above
glibc's default mmap threshold), and glibc hands freed memory back to the kernel, so each frame's
buffers would be fresh pages, faulted in on first touch. Keeping freed memory in the process lets the
next frame reuse it; peak memory is unchanged, the resident size just no longer shrinks.

Called by the command line (`artistream …`), not on import: a library should not retune the
allocator of the program that imports it.
"""

from __future__ import annotations

import ctypes
import sys

# glibc's mallopt(3) parameters
M_TRIM_THRESHOLD = -1
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3

MMAP_THRESHOLD = 32 << 20  # glibc's upper bound on 64-bit: blocks this large and larger are still mapped
TRIM_THRESHOLD = 1 << 30
TOP_PAD = 16 << 20  # the heap grows by this much more than asked: fewer brk calls


def keep_freed_memory() -> bool:
    """Tune glibc's malloc to keep freed memory for reuse; True when it did (False on other C
    libraries and platforms, where nothing changes)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library already loaded into the process
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all(mallopt(param, value) == 1 for param, value in (
        (M_MMAP_THRESHOLD, MMAP_THRESHOLD), (M_TRIM_THRESHOLD, TRIM_THRESHOLD), (M_TOP_PAD, TOP_PAD)))
