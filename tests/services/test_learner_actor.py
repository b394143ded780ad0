"""services.actors.learner without a cluster: how many batches one sample call asks for, and the
target values computed ahead on a second thread."""

from __future__ import annotations

import os

import torch

from sagmcs.config import load_config
from sagmcs.replay import full_obs_bytes_per_step
from services.actors.learner import CHUNK_BYTES, TargetPrefetch, batches_per_call


def test_a_sample_call_asks_for_sample_batches_while_the_chunk_fits():
    assert batches_per_call(load_config("small")) == 8
    assert batches_per_call(load_config("small", ["services.sample_batches=3"])) == 3


def test_large_batches_come_fewer_per_call_and_never_none():
    paper = load_config("paper")
    assert 2 * paper.learning.batch_size * full_obs_bytes_per_step(paper.env) > CHUNK_BYTES
    assert batches_per_call(paper) == 1
    cfg = load_config("small", ["learning.batch_size=128"])
    per_batch = 2 * 128 * full_obs_bytes_per_step(cfg.env)
    assert batches_per_call(cfg) == min(8, CHUNK_BYTES // per_batch) < 8


def test_a_group_rank_sizes_its_chunk_by_its_share_of_the_batch():
    # paper-cpu's 64-row batches come one per call; a rank of two takes 32-row shares two per
    # call, so its next share is at hand while it trains (its targets computed ahead)
    assert batches_per_call(load_config("paper-cpu")) == 1
    assert batches_per_call(load_config("paper-cpu", ["services.num_learners=2"])) == 2


def test_a_chunk_never_asks_a_shard_for_more_rows_than_it_holds():
    cfg = load_config("tiny", ["replay.capacity=100", "replay.min_size=20"])   # 50 steps a shard
    k = batches_per_call(cfg)
    assert k == 49 * 2 // cfg.learning.batch_size and k * cfg.learning.batch_size / 2 < 50
    small_shards = load_config("tiny", ["env.episode_length=10", "replay.capacity=20",
                                        "replay.min_size=20"])                # 10 steps a shard
    assert batches_per_call(small_shards) == 1


def test_target_values_computed_ahead_give_the_updates_the_learner_makes_alone():
    from sagmcs.bench import _sample_batch_source
    from sagmcs.learning.learner import make_learner
    cfg = load_config("tiny", ["learning.target_update_interval=3"])
    replay = _sample_batch_source(cfg, 0, episodes=2)
    batches = [replay.sample(cfg.learning.batch_size, rng=i) for i in range(8)]
    torch.manual_seed(0)
    alone = make_learner(cfg)
    torch.manual_seed(0)
    ahead = TargetPrefetch(make_learner(cfg), tuple(sorted(os.sched_getaffinity(0))))
    for i, batch in enumerate(batches):
        assert alone.update(batch) == ahead.update(batch, batches[i + 1] if i + 1 < 8 else None)
    # the target is copied after every 3rd update: updates 2, 3, 5, 6 and 8 got their values
    # ahead, 1 (nothing before it), 4 and 7 (right after a copy) computed them themselves
    assert ahead.used == 5
    mine, theirs = alone.state_dict(), ahead.learner.state_dict()
    for key in ("model", "target"):
        for name, value in mine[key].items():
            assert torch.equal(value, theirs[key][name]), (key, name)


def test_target_values_computed_for_another_batch_are_not_used():
    from sagmcs.bench import _sample_batch_source
    from sagmcs.learning.learner import make_learner
    cfg = load_config("tiny")
    replay = _sample_batch_source(cfg, 0, episodes=2)
    one, two, three = (replay.sample(cfg.learning.batch_size, rng=i) for i in range(3))
    torch.manual_seed(0)
    alone = make_learner(cfg)
    torch.manual_seed(0)
    ahead = TargetPrefetch(make_learner(cfg), tuple(sorted(os.sched_getaffinity(0))))
    assert alone.update(one) == ahead.update(one, two)
    assert alone.update(three) == ahead.update(three, None)     # not the batch computed ahead
    assert ahead.used == 0
