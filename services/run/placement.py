"""Cores for the learner (DESIGN §4.1): on a one-node cluster on the driver's machine, the learner
runs on cores of its own and every other component of the run on the rest, so that the rollout
actors, shards and evaluator never land on the learner's core and stall its update (measured in
``docs/benchmarks.md``: 72 → 50 ms per ``small`` update on 2 cores).

    plan = plan_cores(cfg)                   # None: several nodes, or too few cores to split
    threads = learner_threads(cfg, plan)     # torch threads for the learner
    pin(pid, plan.learner)                   # each component's process, again after a restart
    renice(pid, LEARNER_NICE)                # the learner's, at the others' priority

The driver pins the processes by pid (every thread of them; threads started later inherit it).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import ray


@dataclass(frozen=True)
class CorePlan:
    learner: tuple[int, ...]
    """The learner's cores."""
    others: tuple[int, ...]
    """The cores of the rollout actors, replay shards and evaluator."""


#: The learner's niceness on its own cores. Ray starts its workers at 15, below the raylet, GCS,
#: driver and the worker's own io thread (0), which then take the learner's core whenever they
#: wake (``docs/benchmarks.md``: its thread ran 89 % of its update time, 95 % at 0).
LEARNER_NICE = 0


def split_cores(cpus: list[int], num_actors: int, learner_threads: int = 0) -> CorePlan | None:
    """The plan for ``cpus``: ``learner_threads`` cores for the learner (0: all but
    ⌈num_actors / 2⌉ — rate-limited rollout actors need a fraction of a core each) and the rest for
    the others; None when fewer than two cores or no core would be left for the others."""
    cpus = sorted(cpus)
    if len(cpus) < 2:
        return None
    keep = learner_threads or len(cpus) - max(1, math.ceil(num_actors / 2))
    if not 1 <= keep < len(cpus):
        return None
    return CorePlan(tuple(cpus[:keep]), tuple(cpus[keep:]))


def plan_cores(cfg) -> CorePlan | None:
    """:func:`split_cores` of the driver's cores (no more than the cluster's CPUs) when
    ``services.pin_cores`` is set and the cluster is one node, the driver's own; else None."""
    if not cfg.services.pin_cores or not hasattr(os, "sched_getaffinity"):
        return None
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    if len(nodes) != 1 or nodes[0]["NodeID"] != ray.get_runtime_context().get_node_id():
        return None
    cpus = sorted(os.sched_getaffinity(0))[:int(ray.cluster_resources().get("CPU", 0))]
    return split_cores(cpus, cfg.services.num_actors, cfg.services.learner_threads)


def learner_threads(cfg, plan: CorePlan | None) -> int:
    """Torch threads of the learner: one per core of its plan, else ``services.learner_threads``
    (0: the CPU count of its machine)."""
    if plan is not None:
        return len(plan.learner)
    return cfg.services.learner_threads or os.cpu_count() or 1


def pin(pid: int | None, cpus: tuple[int, ...]) -> bool:
    """Every thread of process ``pid`` onto ``cpus``; False when it is gone or may not be moved."""
    return _each_thread(pid, lambda tid: os.sched_setaffinity(tid, cpus))


def renice(pid: int | None, nice: int) -> bool:
    """Every thread of process ``pid`` at niceness ``nice``; False when it is gone or may not be
    (raising a priority needs CAP_SYS_NICE: then it stays as it was)."""
    return _each_thread(pid, lambda tid: os.setpriority(os.PRIO_PROCESS, tid, int(nice)))


def _each_thread(pid: int | None, apply) -> bool:
    """``apply(tid)`` for every thread of process ``pid``; True when it worked for one at least."""
    if pid is None:
        return False
    try:
        tids = [int(t) for t in os.listdir(Path("/proc") / str(pid) / "task")]
    except OSError:
        return False
    done = False
    for tid in tids:
        try:
            apply(tid)
            done = True
        except OSError:          # the thread ended meanwhile, or not ours to change
            pass
    return done


__all__ = ["CorePlan", "LEARNER_NICE", "learner_threads", "pin", "plan_cores", "renice",
           "split_cores"]
