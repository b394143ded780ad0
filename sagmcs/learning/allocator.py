"""glibc malloc settings for the processes that train: freed memory is kept for reuse.

A learner update allocates and frees the same few hundred MiB of activations every time. glibc
serves large blocks with fresh ``mmap`` pages and trims freed heap back to the OS, so each update
paid ≈ 2,700 page faults and 4–6 ms of kernel time (``small`` preset, one thread, ≈ 10 % of an
update; docs/benchmarks.md). With large blocks on the heap and no trimming, after the first
updates none are left. glibc's mmap threshold stops at 32 MiB, so blocks above it (``paper-cpu``'s
local-window activations are 60 MiB: 1,280 agents × 16 × 27 × 27 floats) would still be mapped
afresh each time (2,000–30,000 faults an update there); mmap is therefore switched off and every
block comes from the heap. The price: a process keeps its peak heap (it would reach it again on
the next update anyway). ``SAGMCS_KEEP_FREED_MEMORY=0`` leaves glibc's defaults.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_MMAP_MAX = -1, -3, -4
#: glibc's largest allowed mmap threshold on 64-bit.
MMAP_THRESHOLD = 32 << 20
TRIM_THRESHOLD = 2 ** 31 - 1           # the largest an int argument holds


def keep_freed_memory() -> bool:
    """Sets the two thresholds and turns mmap off in this process; True when glibc took them."""
    if os.environ.get("SAGMCS_KEEP_FREED_MEMORY", "1") == "0" or not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all(mallopt(option, value) for option, value in (
        (M_MMAP_THRESHOLD, MMAP_THRESHOLD), (M_TRIM_THRESHOLD, TRIM_THRESHOLD), (M_MMAP_MAX, 0)))
