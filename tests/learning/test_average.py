"""Polyak averaging of the policy (``learning.policy_average``): the evaluated weights are the
exponential moving average of the online weights after each update, resume continues it exactly,
and without it the evaluated weights are the acting ones."""

import io

import numpy as np
import pytest
import torch

from sagmcs.config import ConfigError, load_config
from sagmcs.learning.learner import make_learner
from tests.learning.test_learner import _replay

KINDS = {"ms_sdrgn": [], "maac": ["model.kind=maac"]}


def _cfg(kind, decay):
    return load_config("tiny", KINDS[kind] + ["learning.batch_size=8", "learning.lr=0.01",
                                              f"learning.policy_average={decay}"])


def _batches(cfg, learner, n):
    replay = _replay(cfg, getattr(learner.model, "hidden_size", 0))
    rng = np.random.default_rng(0)
    return [replay.sample(8, rng) for _ in range(n)]


@pytest.mark.parametrize("kind", list(KINDS))
def test_the_evaluated_weights_are_the_moving_average_of_the_online_weights(kind):
    decay = 0.6
    cfg = _cfg(kind, decay)
    torch.manual_seed(0)
    learner = make_learner(cfg)
    expected = None
    for batch in _batches(cfg, learner, 4):
        learner.update(batch)
        online = learner.policy_weights()
        expected = online if expected is None else {
            k: decay * expected[k] + (1 - decay) * online[k] for k in online}
    averaged = learner.evaluation_weights()
    assert set(averaged) == set(expected)
    for k in expected:
        torch.testing.assert_close(averaged[k], expected[k], rtol=1e-5, atol=1e-6)
    moved = [k for k in expected if not torch.equal(averaged[k], learner.policy_weights()[k])]
    assert moved, "after four updates at lr 0.01 the average must differ from the online weights"


@pytest.mark.parametrize("kind", list(KINDS))
def test_without_an_average_the_evaluated_weights_are_the_acting_ones(kind):
    cfg = _cfg(kind, 0.0)
    learner = make_learner(cfg)
    for batch in _batches(cfg, learner, 2):
        learner.update(batch)
    acting, evaluated = learner.policy_weights(), learner.evaluation_weights()
    assert all(torch.equal(acting[k], evaluated[k]) for k in acting)
    assert "policy" not in learner.state_dict()


def _through_a_file(state):
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


@pytest.mark.parametrize("kind", list(KINDS))
def test_a_resumed_learner_continues_the_average_exactly(kind):
    cfg = _cfg(kind, 0.9)
    torch.manual_seed(0)
    first = make_learner(cfg)
    batches = _batches(cfg, first, 5)
    for batch in batches[:3]:
        first.update(batch)
    state = _through_a_file(first.state_dict())
    assert int(state["policy_averaged"]) == 3
    second = make_learner(cfg)
    second.load_state_dict(state)
    for batch in batches[3:]:
        torch.manual_seed(1)
        first.update(batch)
        torch.manual_seed(1)
        second.update(batch)
    a, b = first.evaluation_weights(), second.evaluation_weights()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_state_without_an_average_starts_it_at_the_next_update():
    cfg = _cfg("ms_sdrgn", 0.9)
    old = make_learner(_cfg("ms_sdrgn", 0.0))
    batches = _batches(cfg, old, 3)
    for batch in batches[:2]:
        old.update(batch)
    learner = make_learner(cfg)
    learner.load_state_dict(_through_a_file(old.state_dict()))
    learner.update(batches[2])
    acting, evaluated = learner.policy_weights(), learner.evaluation_weights()
    assert all(torch.equal(acting[k], evaluated[k]) for k in acting)


@pytest.mark.parametrize("value", ["1.0", "-0.1", "1.5"])
def test_a_decay_outside_0_to_1_is_one_line(value):
    with pytest.raises(ConfigError, match="learning.policy_average"):
        load_config("tiny", [f"learning.policy_average={value}"])
