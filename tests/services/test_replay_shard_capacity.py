"""How many env steps a replay shard holds: ``replay.capacity / S``, lowered to fit the byte
budget ``replay.max_bytes / S`` and never below one episode."""

import pytest

from sagmcs.config import load_config
from sagmcs.replay import CompactReplay
from services.actors.replay_shard import shard_capacity

H = 16


@pytest.mark.parametrize("shards", [1, 2, 3])
def test_capacity_is_split_across_shards_within_the_budget(shards):
    cfg = load_config("tiny", ["replay.capacity=6000"])
    assert shard_capacity(cfg, shards, H) == 6000 // shards


@pytest.mark.parametrize("shards", [1, 2])
def test_a_tight_byte_budget_lowers_the_capacity_to_fit(shards):
    cfg = load_config("tiny", ["replay.capacity=6000"])
    full = CompactReplay(cfg.env, 6000 // shards, H).nbytes()
    budget = full // 3 * shards                       # a third of what the steps would take
    tight = load_config("tiny", ["replay.capacity=6000", f"replay.max_bytes={budget}"])
    steps = shard_capacity(tight, shards, H)
    assert steps < 6000 // shards
    assert CompactReplay(tight.env, steps, H).nbytes() <= budget / shards
    assert CompactReplay(tight.env, 2 * steps, H).nbytes() > budget / shards   # not far below


def test_never_below_one_episode():
    cfg = load_config("tiny", ["replay.capacity=6000", "replay.max_bytes=1"])
    assert shard_capacity(cfg, 2, H) == cfg.env.episode_length
