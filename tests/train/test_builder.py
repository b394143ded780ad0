"""The one builder of a run's parts (the serial trainer's and the actors')."""

from __future__ import annotations

import pytest

from sagmcs.config import load_config
from sagmcs.models import build_model, recurrent_size
from sagmcs.train.builder import Builder


@pytest.mark.parametrize("overrides", [[], ["model.recurrent=false"], ["model.kind=dgn"],
                                       ["model.kind=dqn"], ["model.kind=maac"]])
def test_recurrent_size_from_the_config_is_the_networks(overrides):
    cfg = load_config("tiny", overrides)
    assert recurrent_size(cfg.model) == getattr(build_model(cfg.model, cfg.env), "hidden_size", 0)


def test_the_parts_follow_the_config():
    cfg = load_config("tiny", ["services.envs_per_actor=3", "replay.min_size=7",
                               "learning.batch_size=5", "replay.samples_per_insert=2.5"])
    builder = Builder(cfg)
    env = builder.make_env()
    assert env.num_envs == 3 and builder.make_env(num_envs=2).num_envs == 2
    replay = builder.make_replay(100, seed=1)
    assert replay.hidden_size == builder.recurrent_size == cfg.model.hidden
    limiter = builder.make_rate_limiter()
    assert (limiter.min_size, limiter.spi, limiter.error_buffer) == (7, 2.5, 5)
    assert builder.make_rate_limiter(min_size=3).min_size == 3
    actor = builder.make_actor(seed=4, mode="eval")
    assert actor.cfg is cfg and actor.model is not builder.make_actor(seed=4).model
    learner = builder.make_learner()
    assert sum(p.numel() for p in learner.model.parameters()) == \
        sum(p.numel() for p in actor.model.parameters())
