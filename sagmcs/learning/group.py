"""A learner group: data-parallel learning over N processes with ``torch.distributed`` (gloo on a
CPU, NCCL on GPUs). Each rank computes the loss of its share of the global batch; the gradients
of the network and the temperature are averaged over the group by one ``all_reduce`` an update
(:class:`GradientAverage`), so that every rank makes the update one learner would make on the
whole batch (the losses are means over the batch) and the ranks' parameters, targets and
temperature stay the same update after update. The all-reduce runs while the rank computes the
target values of its next batch: the wait for the slower rank, which a collective in the backward
pass (``DistributedDataParallel``'s buckets) would spend idle, does work the next update needs
(docs/benchmarks.md).

    join_group(rank, world_size, "127.0.0.1", port)        # every rank, same port
    learner = make_learner(cfg)                              # sees the group: data-parallel
    going = group_agrees(batch is not None)                  # all ranks update, or none
    while going:
        following = next_share()                             # None: this rank stops after
        stats = learner.update(batch, ahead=following)       # its targets while reducing
        batch, going = following, learner.group_goes_on     # every rank had its next share
    leave_group()
"""

from __future__ import annotations

import datetime
import time
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

#: Seconds a collective waits for the other ranks before it fails (a dead rank ends the group).
GROUP_TIMEOUT_S = 120.0


def group_backend(device: torch.device | str = "cpu") -> str:
    """The ``torch.distributed`` backend for learners on ``device``: gloo on a CPU; on a GPU NCCL
    for CUDA tensors (the gradients) beside gloo for CPU ones (:func:`group_agrees`' vote), one
    process group with both (NCCL refuses CPU tensors; gloo reduces CUDA ones through the host)."""
    if torch.device(device).type == "cuda" and dist.is_nccl_available():
        return "cpu:gloo,cuda:nccl"
    return "gloo"


def join_group(rank: int, world_size: int, host: str, port: int, backend: str | None = None,
               timeout_s: float = GROUP_TIMEOUT_S, device: torch.device | str = "cpu") -> None:
    """Joins the process group of ``world_size`` ranks rendezvousing at ``host:port`` (rank 0
    listens there); ``backend`` None: :func:`group_backend` of the learners' ``device``."""
    dist.init_process_group(backend or group_backend(device), init_method=f"tcp://{host}:{int(port)}",
                            rank=int(rank), world_size=int(world_size),
                            timeout=datetime.timedelta(seconds=timeout_s))


def leave_group() -> None:
    """Leaves the group in step with the other ranks (a barrier first: no rank tears its
    connections down while another still reduces)."""
    if in_group():
        try:
            dist.barrier()
        finally:
            dist.destroy_process_group()


def exit_rank(queue=None, code: int = 0) -> None:
    """Ends a rank process started for a group (benchmarks, tests): flushes ``queue`` (a
    multiprocessing queue it answered on), then exits without the interpreter's teardown, where
    gloo's threads may abort the process ("terminate called without an active exception")."""
    import os
    import sys
    if queue is not None:
        queue.close()
        queue.join_thread()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def in_group() -> bool:
    return dist.is_available() and dist.is_initialized()


def group_size() -> int:
    """Ranks of the group this process is in (1: none)."""
    return dist.get_world_size() if in_group() else 1


def group_rank() -> int:
    return dist.get_rank() if in_group() else 0


def group_agrees(flag: bool) -> bool:
    """True when ``flag`` holds on every rank (one tiny all-reduce): a rank without a batch, or
    out of time, stops them all, so the collectives of an update never wait for a rank that
    will not come."""
    if not in_group():
        return bool(flag)
    t = torch.tensor([1 if flag else 0], dtype=torch.int32)
    dist.all_reduce(t, op=dist.ReduceOp.MIN)
    return bool(t.item())


def batch_share(batch: dict[str, Any], rank: int, world_size: int) -> dict[str, Any]:
    """Rank ``rank``'s contiguous share of a batch's rows (every array whose first axis is the
    batch's, nested dicts too); the global batch must split evenly."""
    rows = len(batch["actions"])
    if rows % world_size:
        raise ValueError(f"learning.batch_size: {rows} rows do not split evenly over "
                         f"{world_size} learners")
    share = rows // world_size
    part = slice(rank * share, (rank + 1) * share)

    def cut(value):
        if isinstance(value, dict):
            return {k: cut(v) for k, v in value.items()}
        if isinstance(value, (np.ndarray, torch.Tensor)) and value.ndim and len(value) == rows:
            return value[part]
        return value

    return {k: cut(v) for k, v in batch.items()}


class GradientAverage:
    """The mean over the group of the gradients of ``parameters``, in one ``all_reduce`` of a
    flat buffer that runs in the background between :meth:`start` and :meth:`finish`; the
    constructor gives every rank rank 0's parameters. Outside a group both calls do nothing.

        averaged = GradientAverage(params)
        loss.backward()
        averaged.start(vote)        # the all-reduce begins; vote: this rank goes on after it
        ...                         # work that needs no gradients (the next batch's targets)
        goes_on = averaged.finish() # every gradient is the group's mean; every rank voted yes

    The vote rides in the same all-reduce (one more float), so that a loop that asks whether
    every rank has its next batch needs no collective of its own (:func:`group_agrees`) between
    updates: every collective is a wait for the slowest rank.
    """

    def __init__(self, parameters):
        self.parameters = [p for p in parameters if p.requires_grad]
        self.world = group_size()
        self.flat: torch.Tensor | None = None
        self.work = None
        self.wait_s = 0.0      # seconds :meth:`finish` waited: the all-reduce and slower ranks
        if self.world > 1:
            with torch.no_grad():
                weights = torch.cat([p.detach().reshape(-1) for p in self.parameters])
                dist.broadcast(weights, src=0)
                self._scatter(weights, [p.data for p in self.parameters])

    def start(self, vote: bool = True) -> None:
        self.vote = bool(vote)
        if self.world == 1:
            return
        missing = [i for i, p in enumerate(self.parameters) if p.grad is None]
        if missing:       # (a rank that skipped it would step differently from the others)
            raise RuntimeError(f"learner group: parameter {missing[0]} of {len(self.parameters)} "
                               "has no gradient; every parameter must be in every update's loss")
        size = sum(p.numel() for p in self.parameters)
        if self.flat is None:
            self.flat = torch.empty(size + 1, dtype=self.parameters[0].grad.dtype,
                                    device=self.parameters[0].grad.device)
        torch.cat([p.grad.reshape(-1) for p in self.parameters], out=self.flat[:size])
        self.flat[size] = 1.0 if vote else 0.0
        self.work = dist.all_reduce(self.flat, op=dist.ReduceOp.SUM, async_op=True)

    def finish(self) -> bool:
        """Waits for the all-reduce; returns whether every rank voted to go on."""
        if self.work is None:
            return self.vote
        started = time.perf_counter()
        self.work.wait()
        self.wait_s += time.perf_counter() - started
        self.work = None
        votes = int(round(float(self.flat[-1])))
        self.flat.div_(self.world)
        self._scatter(self.flat, [p.grad for p in self.parameters])
        return votes == self.world

    def _scatter(self, flat: torch.Tensor, tensors: list[torch.Tensor]) -> None:
        """Copies ``flat``'s piece of each parameter into ``tensors``."""
        offset = 0
        for p, t in zip(self.parameters, tensors):
            t.copy_(flat[offset:offset + p.numel()].view_as(t))
            offset += p.numel()


def gradient_bytes(model: torch.nn.Module) -> int:
    """Bytes one update all-reduces for ``model`` (its trainable parameters' gradients)."""
    return sum(p.numel() * p.element_size() for p in model.parameters() if p.requires_grad)


__all__ = ["group_backend", "join_group", "leave_group", "exit_rank", "in_group", "group_size", "group_rank", "group_agrees",
           "batch_share", "GradientAverage", "gradient_bytes", "GROUP_TIMEOUT_S"]
