"""glibc malloc settings for the processes that train: freed memory is kept for reuse.

A learner update allocates and frees the same few hundred MiB of activations every time. glibc
serves large blocks with fresh ``mmap`` pages and trims freed heap back to the OS, so each update
paid ≈ 2,700 page faults and 4–6 ms of kernel time (``small`` preset, one thread, ≈ 10 % of an
update; docs/benchmarks.md). With large blocks on the heap and no trimming, after the first
updates none are left. The price: a process keeps its peak heap (it would reach it again on the
next update anyway). ``SAGMCS_KEEP_FREED_MEMORY=0`` leaves glibc's defaults.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: glibc's largest allowed mmap threshold on 64-bit; larger blocks are still mmapped.
MMAP_THRESHOLD = 32 << 20
TRIM_THRESHOLD = 2 ** 31 - 1           # the largest an int argument holds


def keep_freed_memory() -> bool:
    """Sets the two thresholds in this process; True when glibc took them."""
    if os.environ.get("SAGMCS_KEEP_FREED_MEMORY", "1") == "0" or not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
