"""A learner group on a real 2-process gloo group (127.0.0.1): two learners fed the two halves of
each batch make, update after update, the parameters and temperature one learner makes on the
whole batches; without the group's all-reduce they do not (the check can fail)."""

from __future__ import annotations

import socket

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from sagmcs.config import load_config
from sagmcs.learning.group import (batch_share, exit_rank, group_agrees, join_group,
                                   leave_group)
from sagmcs.learning.learner import make_learner

QUICK = ["learning.batch_size=8", "learning.target_update_interval=2", "learning.precision=fp32",
         "model.hidden=32", "model.head_dim=8", "learning.lr=0.003"]
UPDATES = 4


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def batches(cfg):
    from sagmcs.bench import _sample_batch_source
    from sagmcs.models import recurrent_size
    replay = _sample_batch_source(cfg, recurrent_size(cfg.model), episodes=2)
    rng = np.random.default_rng(3)
    return [replay.sample(cfg.learning.batch_size, rng) for _ in range(UPDATES)]


def snapshot(learner) -> dict:
    """Plain arrays (a queue between processes copies them; tensors would go by shared memory)."""
    return {"model": {k: v.numpy().copy() for k, v in learner.model.state_dict().items()},
            "target": {k: v.numpy().copy() for k, v in learner.target.state_dict().items()},
            "alpha": learner.temperature}


def rank_main(rank: int, port: int, synced: bool, out) -> None:
    torch.set_num_threads(1)
    cfg = load_config("tiny", QUICK)
    join_group(rank, 2, "127.0.0.1", port)
    try:
        if not synced:                # the planted fault: the group exists, nothing is reduced
            from sagmcs.learning.group import GradientAverage
            GradientAverage.start = lambda self, vote=True: setattr(self, "vote", vote)
            GradientAverage.finish = lambda self: self.vote
        torch.manual_seed(rank + 1)   # different initial weights: the group must even them out
        learner = make_learner(cfg)
        steps, shares, votes = [], [batch_share(b, rank, 2) for b in batches(cfg)], []
        for i, share in enumerate(shares):
            assert group_agrees(True)
            # the next share's target values while the gradients reduce, as the actor does;
            # rank 1 gives no next share at the third update (so it computes the fourth's
            # targets in the fourth, rank 0 ahead), both none at the last
            following = shares[i + 1] if i + 1 < len(shares) and (rank, i) != (1, 2) else None
            learner.update(share, ahead=following)
            votes.append(learner.group_goes_on)
            steps.append(snapshot(learner))
            # computed ahead when given, except before a target copy (every 2nd update here)
            assert (learner.ahead is not None) == (following is not None and i % 2 == 0)
        assert learner.ahead_used == (2 if rank == 0 else 1)
        if synced:                    # the vote rides in the gradients' all-reduce
            assert votes == [True, True, False, False], votes
        out.put((rank, steps))
        leave_group()
    except BaseException:
        import traceback
        traceback.print_exc()
        out.put((rank, None))         # the test fails at once, not at the queue's timeout
        exit_rank(out, 1)
    exit_rank(out, 0)


def run_group(synced: bool) -> dict[int, list]:
    ctx = mp.get_context("spawn")
    out, port = ctx.Queue(), free_port()
    procs = [ctx.Process(target=rank_main, args=(r, port, synced, out)) for r in range(2)]
    for p in procs:
        p.start()
    try:
        results = dict(out.get(timeout=180) for _ in procs)
        assert all(steps is not None for steps in results.values()), "a rank failed"
    finally:
        for p in procs:
            p.join(timeout=60)
            if p.is_alive():
                p.kill()
    assert all(p.exitcode == 0 for p in procs), [p.exitcode for p in procs]
    return results


def one_learner() -> list:
    torch.set_num_threads(1)
    cfg = load_config("tiny", QUICK)
    torch.manual_seed(1)              # rank 0's initial weights
    learner = make_learner(cfg)
    steps = []
    for batch in batches(cfg):
        learner.update(batch)
        steps.append(snapshot(learner))
    return steps


def max_gap(a: list, b: list) -> float:
    gap = 0.0
    for x, y in zip(a, b):
        for part in ("model", "target"):
            gap = max(gap, *(float(np.abs(x[part][k] - y[part][k]).max()) for k in x[part]))
        gap = max(gap, abs(x["alpha"] - y["alpha"]))
    return gap


@pytest.mark.slow
def test_two_learners_on_half_batches_update_as_one_on_the_whole():
    whole = one_learner()
    group = run_group(synced=True)
    assert max_gap(group[0], group[1]) == 0.0           # the ranks hold the same state
    assert max_gap(group[0], whole) < 1e-5, max_gap(group[0], whole)
    moved = max(float(np.abs(whole[-1]["model"][k] - whole[0]["model"][k]).max())
                for k in whole[0]["model"])
    assert moved > 1e-3                                  # the updates did change the weights


@pytest.mark.slow
def test_without_the_all_reduce_the_group_does_not_match():
    whole = one_learner()
    group = run_group(synced=False)
    assert max_gap(group[0], whole) > 1e-3


def test_a_batch_share_is_its_rows_of_every_array():
    batch = {"actions": np.arange(8), "obs": {"local": np.arange(16).reshape(8, 2)},
             "discount": np.ones(8), "gamma": 0.99}
    half = batch_share(batch, 1, 2)
    assert half["actions"].tolist() == [4, 5, 6, 7] and half["obs"]["local"].shape == (4, 2)
    assert half["gamma"] == 0.99
    with pytest.raises(ValueError, match="split evenly"):
        batch_share(batch, 0, 3)


def test_the_backend_is_gloo_on_a_cpu_and_nccl_beside_gloo_on_a_gpu(monkeypatch):
    import torch.distributed as dist
    from sagmcs.learning.group import group_backend
    assert group_backend("cpu") == group_backend(torch.device("cpu")) == "gloo"
    monkeypatch.setattr(dist, "is_nccl_available", lambda: True)
    assert group_backend("cuda") == group_backend(torch.device("cuda", 0)) == "cpu:gloo,cuda:nccl"
    monkeypatch.setattr(dist, "is_nccl_available", lambda: False)      # a torch built without it
    assert group_backend("cuda") == "gloo"
