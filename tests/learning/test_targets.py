"""sagmcs.learning.targets: the target network's values computed outside the learner (as a
replay shard does) give the learner's own updates, and only for the target version asked."""

import numpy as np
import torch

from sagmcs.bench import _sample_batch_source
from sagmcs.config import load_config
from sagmcs.learning.learner import make_learner
from sagmcs.learning.targets import TargetNetwork


def _batches(cfg, n):
    replay = _sample_batch_source(cfg, 0, episodes=2)
    return [replay.sample(cfg.learning.batch_size, rng=i) for i in range(n)]


def test_values_computed_outside_are_the_learners_own():
    cfg = load_config("tiny")
    learner = make_learner(cfg)
    batch, = _batches(cfg, 1)
    targets = TargetNetwork(cfg)
    assert targets.values_of(batch, slice(None), 0) is None      # nothing sent yet
    targets.load(learner.target_weights(), learner.target_version)
    values = targets.values_of(batch, slice(None), 0)
    assert values.shape[0] == cfg.learning.batch_size
    assert torch.equal(torch.from_numpy(values), learner.target_values(batch))
    assert targets.values_of(batch, slice(None), 1) is None      # not the version it holds


def test_updates_with_values_from_outside_equal_the_learners_alone_across_target_copies():
    cfg = load_config("tiny", ["learning.target_update_interval=3"])
    batches = _batches(cfg, 8)
    torch.manual_seed(0)
    alone = make_learner(cfg)
    torch.manual_seed(0)
    helped = make_learner(cfg)
    targets = TargetNetwork(cfg)
    for batch in batches:
        if targets.version != helped.target_version:     # the learner sends each new target
            targets.load(helped.target_weights(), helped.target_version)
        given = torch.from_numpy(targets.values_of(batch, slice(None), helped.target_version))
        assert alone.update(batch) == helped.update(batch, next_q=given)
    assert helped.target_version == 2
    mine, theirs = alone.state_dict(), helped.state_dict()
    for key in ("model", "target"):
        for name, value in mine[key].items():
            assert torch.equal(value, theirs[key][name]), (key, name)


def test_the_values_of_some_rows_are_those_rows_values_of_the_whole_batch():
    cfg = load_config("tiny", ["learning.target_update_interval=1"])
    learner = make_learner(cfg)
    batch, other = _batches(cfg, 2)
    targets = TargetNetwork(cfg)
    targets.load(learner.target_weights(), 0)
    before = targets.values_of(batch, slice(None), 0)
    learner.update(other)                               # a copy: target 1 differs from target 0
    targets.load(learner.target_weights(), 1)
    assert targets.values_of(batch, slice(1, None, 3), 0) is None      # not the loaded version
    rows = slice(1, None, 3)
    some = targets.values_of(batch, rows, 1)
    # (of fewer rows than the whole batch: equal up to float rounding, not bit for bit)
    assert np.allclose(some, learner.target_values(batch).numpy()[rows], rtol=1e-5, atol=1e-6)
    assert not np.allclose(some, before[rows])
