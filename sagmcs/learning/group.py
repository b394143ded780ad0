"""A learner group: data-parallel learning over N processes with ``torch.distributed`` (gloo on a
CPU, NCCL on GPUs). Each rank computes the loss of its share of the global batch; the network's
gradients are averaged over the group by torch's ``DistributedDataParallel`` (its buckets overlap
the all-reduce with the backward pass) and the temperature's by one ``all_reduce``, so that every
rank makes the update one learner would make on the whole batch (the losses are means over the
batch) and the ranks' parameters, targets and temperature stay the same update after update.

    join_group(rank, world_size, "127.0.0.1", port)        # every rank, same port
    learner = make_learner(cfg)                              # sees the group: data-parallel
    while group_agrees(batch is not None):                   # all ranks update, or none
        stats = learner.update(batch_share(batch, rank, world_size))
    leave_group()
"""

from __future__ import annotations

import datetime
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

#: Seconds a collective waits for the other ranks before it fails (a dead rank ends the group).
GROUP_TIMEOUT_S = 120.0


def join_group(rank: int, world_size: int, host: str, port: int, backend: str | None = None,
               timeout_s: float = GROUP_TIMEOUT_S) -> None:
    """Joins the process group of ``world_size`` ranks rendezvousing at ``host:port`` (rank 0
    listens there); ``backend`` None: NCCL where CUDA is in use, else gloo."""
    if backend is None:
        backend = "nccl" if torch.cuda.is_available() and torch.cuda.is_initialized() else "gloo"
    dist.init_process_group(backend, init_method=f"tcp://{host}:{int(port)}", rank=int(rank),
                            world_size=int(world_size),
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


def data_parallel(model: torch.nn.Module) -> torch.nn.Module:
    """``model`` wrapped to average its gradients over the group (the model itself outside one);
    the wrapper first gives every rank rank 0's parameters."""
    if group_size() == 1:
        return model
    from torch.nn.parallel import DistributedDataParallel
    return DistributedDataParallel(model)


def average_gradient(parameter: torch.nn.Parameter) -> None:
    """The mean of ``parameter``'s gradient over the group (the temperature's, outside DDP)."""
    if group_size() > 1 and parameter.grad is not None:
        dist.all_reduce(parameter.grad, op=dist.ReduceOp.SUM)
        parameter.grad.div_(group_size())


def gradient_bytes(model: torch.nn.Module) -> int:
    """Bytes one update all-reduces for ``model`` (its trainable parameters' gradients)."""
    return sum(p.numel() * p.element_size() for p in model.parameters() if p.requires_grad)


__all__ = ["join_group", "leave_group", "exit_rank", "in_group", "group_size", "group_rank", "group_agrees",
           "batch_share", "data_parallel", "average_gradient", "gradient_bytes", "GROUP_TIMEOUT_S"]
