"""``sagmcs bench learner --learners 1,2,…``: a learner group alone (``sagmcs.learning.group``) on a
pre-filled replay, N processes of one thread each pinned to a core of their own where there are
enough, the same global batch split over them; updates/s of the group, and what one update's
all-reduce costs (bytes, ms) so that a cluster network's cost can be read off, and the share of
its time each rank waited in it (for the all-reduce and for the slower ranks: a group steps at the
pace of its slowest core). With several rounds the sizes take turns (1, 2, 1, 2, …), round i
moves every rank i cores on (so that one learner is timed on each core), and each size reports
its median: on a shared VM one size's updates/s moves by up to a third from one minute to the
next, and one core's speed apart from the other's (docs/benchmarks.md), more than the effect a
comparison of one run each would read."""

from __future__ import annotations

import os
import socket
import statistics
import time
from typing import Any

import numpy as np

from sagmcs.config import Config

#: Timed all-reduces of one update's gradient bytes, for their median.
ALLREDUCE_REPEATS = 20


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank(rank: int, world: int, port: int, cfg: Config, seconds: float, shift: int,
          out) -> None:
    import torch
    import torch.distributed as dist

    from sagmcs.bench import _sample_batch_source
    from sagmcs.learning.group import (batch_share, exit_rank, gradient_bytes, group_agrees,
                                       join_group, leave_group)
    from sagmcs.learning.learner import make_learner
    from sagmcs.models import recurrent_size
    cores = sorted(os.sched_getaffinity(0))
    core = cores[(rank + shift) % len(cores)]
    os.sched_setaffinity(0, {core})
    torch.set_num_threads(1)
    if world > 1:
        join_group(rank, world, "127.0.0.1", port)
    try:
        learner = make_learner(cfg)
        replay = _sample_batch_source(cfg, recurrent_size(cfg.model))
        rng = np.random.default_rng(rank)
        batches = [batch_share(replay.sample(cfg.learning.batch_size, rng), rank, world)
                   for _ in range(8)]
        for batch in batches[:2]:                                   # warm-up
            learner.update(batch)
        updates, started, waited = 0, time.perf_counter(), learner.group_wait_s
        if world == 1:
            while time.perf_counter() - started < seconds:
                learner.update(batches[updates % len(batches)])
                updates += 1
        going = world > 1 and group_agrees(True)
        while going:
            # as the learner actor does: the next batch's targets while the gradients reduce,
            # and the vote to go on in the same all-reduce
            more = time.perf_counter() - started < seconds
            learner.update(batches[updates % len(batches)],
                           ahead=batches[(updates + 1) % len(batches)] if more else None)
            updates += 1
            going = learner.group_goes_on
        elapsed = time.perf_counter() - started
        row: dict[str, Any] = {"rank": rank, "core": core,
                               "wait_share": (learner.group_wait_s - waited) / elapsed}
        if rank == 0:
            row.update({"learners": world, "updates": updates, "updates_per_s": updates / elapsed,
                        "ms_per_update": 1e3 * elapsed / max(updates, 1),
                        "rows_per_learner": cfg.learning.batch_size // world,
                        "allreduce_bytes": gradient_bytes(learner.model),
                        "targets_ahead": getattr(learner, "ahead_used", 0)})
        if world > 1:
            flat = torch.zeros(gradient_bytes(learner.model) // 4)
            times = []
            for _ in range(ALLREDUCE_REPEATS):
                dist.barrier()
                t = time.perf_counter()
                dist.all_reduce(flat)
                times.append(time.perf_counter() - t)
            row["allreduce_ms"] = 1e3 * statistics.median(times)
        out.put(row)
        leave_group()
    except BaseException:
        import traceback
        traceback.print_exc()
        out.put(None)
        exit_rank(out, 1)
    exit_rank(out, 0)


def _run_group(ctx, cfg: Config, n: int, seconds: float, shift: int = 0) -> dict[str, Any]:
    """One timed run of a group of ``n`` rank processes, rank r on core r + ``shift`` (modulo
    the cores): rank 0's row, with each rank's core and the share of the run it spent waiting
    for the all-reduce (and so for the slower ranks) beside it."""
    out, port = ctx.Queue(), _free_port()
    procs = [ctx.Process(target=_rank, args=(r, n, port, cfg, seconds, shift, out))
             for r in range(n)]
    for p in procs:
        p.start()
    try:
        ranks = []
        while len(ranks) < n and (row := out.get(timeout=600)) is not None:
            ranks.append(row)
    finally:
        for p in procs:
            p.join(timeout=120)
            if p.is_alive():
                p.kill()
    if len(ranks) < n or any(p.exitcode != 0 for p in procs):
        raise RuntimeError(f"bench learner: a learner of the group of {n} failed "
                           f"(exit codes {[p.exitcode for p in procs]})")
    ranks.sort(key=lambda r: r["rank"])
    row = {k: v for k, v in ranks[0].items() if k not in ("rank", "core", "wait_share")}
    row["rank_cores"] = [r["core"] for r in ranks]
    if n > 1:
        row["rank_wait_share"] = [r["wait_share"] for r in ranks]
    return row


def _median_row(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The row of the round with the median updates/s (the lower middle one for an even count),
    with every round's updates/s and all-reduce ms beside it."""
    row = dict(sorted(rows, key=lambda r: r["updates_per_s"])[(len(rows) - 1) // 2])
    row["rounds_updates_per_s"] = [r["updates_per_s"] for r in rows]
    row["rounds_rank_cores"] = [r["rank_cores"] for r in rows]
    if "allreduce_ms" in row:
        row["allreduce_ms"] = statistics.median(r["allreduce_ms"] for r in rows)
    return row


def bench_learner_group(cfg: Config, learners: list[int], seconds: float = 3.0,
                        rounds: int = 1) -> dict[str, Any]:
    """One row per group size: the group's updates/s at ``learning.batch_size`` rows an update
    (split over its learners), its speed-up over one learner, and the all-reduce's bytes and
    median ms (as measured alone, between updates); with ``rounds`` > 1 the sizes take turns
    that many times and each row is the size's median round."""
    import torch.multiprocessing as mp
    for n in learners:
        if cfg.learning.batch_size % n:
            raise ValueError(f"--learners: learning.batch_size {cfg.learning.batch_size} does not "
                             f"split evenly over {n} learners")
    ctx = mp.get_context("spawn")
    measured: dict[int, list[dict[str, Any]]] = {n: [] for n in learners}
    for i in range(rounds):       # round i moves every rank a core on: one learner uses each
        for n in learners:
            measured[n].append(_run_group(ctx, cfg, n, seconds, shift=i))
    runs = [_median_row(measured[n]) for n in learners]
    base = runs[0]["updates_per_s"] if runs and runs[0]["learners"] == 1 else None
    for row in runs:
        row["speedup"] = row["updates_per_s"] / base if base else None
        if "allreduce_ms" in row:
            row["allreduce_share"] = row["allreduce_ms"] / row["ms_per_update"]
    return {"batch_size": cfg.learning.batch_size, "threads_per_learner": 1,
            "cores": len(os.sched_getaffinity(0)), "rounds": rounds, "runs": runs}


__all__ = ["bench_learner_group"]
