"""How many torch threads a training process runs: the cores that are free when it starts.

OpenMP's threads wait for each other at the end of every parallel region, spinning; one that
shares its core with another busy process is descheduled for whole time slices while the
others spin, so two threads on two cores, one of them busy, train slower than one thread
(docs/benchmarks.md, "a busy core"). Counting only the cores that are idle now avoids that.

    torch.set_num_threads(training_threads(args.threads))
"""

from __future__ import annotations

import os

#: A core busier than this (percent, over the sample) is taken by someone else.
BUSY_PERCENT = 50.0


def free_cores(sample_s: float = 0.3) -> int:
    """The CPUs of this process's affinity mask that other processes leave idle now (at least 1)."""
    import psutil
    cpus = sorted(os.sched_getaffinity(0))
    load = psutil.cpu_percent(interval=sample_s, percpu=True)
    return max(1, sum(1 for c in cpus if c < len(load) and load[c] < BUSY_PERCENT))


def training_threads(requested: int | None) -> int:
    """``requested`` (``--threads N``), else OMP_NUM_THREADS where it is set, else the free cores."""
    if requested:
        return int(requested)
    env = os.environ.get("OMP_NUM_THREADS", "")
    return int(env) if env.isdigit() and int(env) > 0 else free_cores()
