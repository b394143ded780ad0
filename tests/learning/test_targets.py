"""sagmcs.learning.targets: the target network's values computed outside the learner (as a
replay shard does) give the learner's own updates, and are used only for its current target."""

import numpy as np
import torch

from sagmcs.bench import _sample_batch_source
from sagmcs.config import load_config
from sagmcs.learning.learner import make_learner
from sagmcs.learning.targets import TargetNetwork, given_target_values, strip_target_values
from sagmcs.replay import concat_batches, deal_batches


def _batches(cfg, n):
    replay = _sample_batch_source(cfg, 0, episodes=2)
    return [replay.sample(cfg.learning.batch_size, rng=i) for i in range(n)]


def test_values_computed_outside_are_the_learners_own():
    cfg = load_config("tiny")
    learner = make_learner(cfg)
    batch, = _batches(cfg, 1)
    targets = TargetNetwork(cfg)
    assert targets.annotate(batch) is batch           # nothing sent yet: nothing added
    targets.load(learner.target_weights(), learner.target_version)
    annotated = targets.annotate(batch)
    assert (annotated["target_version"] == 0).all()
    assert annotated["target_version"].shape == (cfg.learning.batch_size,)
    assert torch.equal(given_target_values(annotated, 0), learner.target_values(batch))
    assert strip_target_values(annotated).keys() == batch.keys()


def test_updates_with_values_from_outside_equal_the_learners_alone_across_target_copies():
    cfg = load_config("tiny", ["learning.target_update_interval=3"])
    batches = _batches(cfg, 8)
    torch.manual_seed(0)
    alone = make_learner(cfg)
    torch.manual_seed(0)
    helped = make_learner(cfg)
    targets, used = TargetNetwork(cfg), 0
    for batch in batches:
        if targets.version != helped.target_version:     # the learner sends each new target
            targets.load(helped.target_weights(), helped.target_version)
        given = given_target_values(targets.annotate(batch), helped.target_version)
        used += given is not None
        assert alone.update(batch) == helped.update(batch, next_q=given)
    assert used == 8 and helped.target_version == 2
    mine, theirs = alone.state_dict(), helped.state_dict()
    for key in ("model", "target"):
        for name, value in mine[key].items():
            assert torch.equal(value, theirs[key][name]), (key, name)


def test_values_of_another_target_or_of_some_rows_only_are_not_used():
    cfg = load_config("tiny")
    learner = make_learner(cfg)
    one, two = _batches(cfg, 2)
    targets = TargetNetwork(cfg)
    targets.load(learner.target_weights(), 0)
    old = targets.annotate(one)
    targets.load(learner.target_weights(), 1)
    new = targets.annotate(two)
    assert given_target_values(old, 1) is None and given_target_values(new, 1) is not None
    assert given_target_values(one, 0) is None                  # a batch without values
    mixed = concat_batches([old, new])
    assert given_target_values(mixed, 1) is None and given_target_values(mixed, 0) is None
    # rows dealt into batches keep their own versions and values
    first, second = deal_batches([old, new], 2)
    half = old["target_version"].shape[0] // 2
    assert (first["target_version"][:half] == 0).all() and (first["target_version"][half:] == 1).all()
    assert np.array_equal(second["target_q"][:half], old["target_q"][half:])
