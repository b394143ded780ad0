"""What a checkpoint and an actor rely on, checked where it lives: a learner's state round-trips
tensor by tensor and the next update after loading equals the uninterrupted one; the weights
handed to actors are detached CPU copies; the acting network's exploration, hidden state and
weights follow what it is given."""

import io

import numpy as np
import pytest
import torch

from sagmcs.config import load_config
from sagmcs.env.batched import SagMcsEnv
from sagmcs.learning import schedules
from sagmcs.learning.actor import NetworkActor
from sagmcs.learning.learner import make_learner
from sagmcs.models import build_model
from tests.learning.test_learner import _replay

KINDS = {"ms_sdrgn": [], "dqn": ["model.kind=dqn"], "maac": ["model.kind=maac"]}


def _same(a, b, where="state"):
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape, where
        assert torch.equal(a, b), where
    elif isinstance(a, dict):
        assert set(a) == set(b), (where, set(a) ^ set(b))
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


def _through_a_file(state):
    """The state as a checkpoint gives it back (torch.save and load: no tensor shared)."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


def _trained(kind, updates=3):
    cfg = load_config("tiny", KINDS[kind] + ["learning.batch_size=8", "learning.alpha_lr=0.05",
                                             "learning.target_update_interval=2"])
    learner = make_learner(cfg)
    replay = _replay(cfg, getattr(learner.model, "hidden_size", 0))
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    for _ in range(updates):
        learner.update(replay.sample(8, rng))
    return cfg, learner, replay


@pytest.mark.parametrize("kind", list(KINDS))
def test_state_round_trips_and_the_next_update_is_the_same(kind):
    cfg, learner, replay = _trained(kind)
    state = learner.state_dict()
    assert state["updates"] == 3 and state["optimizer"]["state"], "no Adam moments to restore"
    fresh = make_learner(cfg)
    fresh.load_state_dict(_through_a_file(state))
    _same(learner.state_dict(), fresh.state_dict())
    assert fresh.updates == 3 and fresh.temperature == learner.temperature
    if kind == "ms_sdrgn":          # α was learned, and came back
        assert learner.temperature != cfg.learning.alpha_init

    batch = replay.sample(8, np.random.default_rng(7))
    torch.manual_seed(1)
    ours = learner.update(batch)
    torch.manual_seed(1)
    theirs = fresh.update(batch)
    assert ours == theirs
    _same(learner.state_dict(), fresh.state_dict(), "after one more update")
    assert fresh.updates == 4


@pytest.mark.parametrize("kind", list(KINDS))
def test_state_is_the_learners_not_a_copy_of_the_initial_one(kind):
    """A fresh learner differs from a trained one in every part the state holds (so the
    round trip above is not equal by accident)."""
    cfg, learner, _ = _trained(kind, updates=4)
    fresh = make_learner(cfg).state_dict()
    trained = learner.state_dict()
    for part in ("model", "target"):
        assert any(not torch.equal(trained[part][k], fresh[part][k]) for k in trained[part]), part
    assert trained["target"].keys() == trained["model"].keys()
    # the target was copied at update 4 (interval 2): equal to the online network now
    _same(trained["target"], trained["model"], "target after a sync")


@pytest.mark.parametrize("kind", list(KINDS))
def test_policy_weights_are_a_detached_cpu_copy(kind):
    _, learner, _ = _trained(kind, updates=1)
    weights = learner.policy_weights()
    model = learner.model.state_dict()
    assert weights.keys() == model.keys()
    for k, v in weights.items():
        assert v.device.type == "cpu" and not v.requires_grad and torch.equal(v, model[k])
        v.add_(1.0)                                    # a copy: the learner is untouched
        assert not torch.equal(v, model[k]), k


def _actor(kind, mode="train", seed=0):
    cfg = load_config("tiny", KINDS[kind] + ["learning.epsilon_soft_floor=0.02"])
    model = build_model(cfg.model, cfg.env)
    return cfg, NetworkActor(cfg, model, seed=seed, mode=mode)


@pytest.mark.parametrize("kind", list(KINDS))
def test_set_progress_follows_the_schedule_of_the_kind(kind):
    cfg, actor = _actor(kind)
    ln = cfg.learning
    assert actor.epsilon == ln.epsilon_start and actor.version == 0 and actor.hidden is None
    for p in (0.0, 0.3, 0.7, 1.0):
        actor.set_progress(p)
        if kind in ("ms_sdrgn", "maac"):
            expected = schedules.epsilon_soft(p, ln.epsilon_start, ln.epsilon_soft_floor)
        else:
            expected = schedules.epsilon_greedy(p, ln.epsilon_start, ln.epsilon_end,
                                                ln.epsilon_decay_fraction)
        assert actor.epsilon == expected, p
    soft = schedules.epsilon_soft(0.7, ln.epsilon_start, ln.epsilon_soft_floor)
    greedy = schedules.epsilon_greedy(0.7, ln.epsilon_start, ln.epsilon_end,
                                      ln.epsilon_decay_fraction)
    assert soft != greedy                         # the two schedules are told apart at 0.7
    _, evaluating = _actor(kind, mode="eval")
    evaluating.set_progress(0.0)
    assert evaluating.epsilon == 0.0


def test_minus_soft_explores_epsilon_greedily():
    cfg = load_config("tiny", ["model.soft=false"])
    actor = NetworkActor(cfg, build_model(cfg.model, cfg.env), seed=0)
    actor.set_progress(0.7)
    ln = cfg.learning
    assert actor.epsilon == schedules.epsilon_greedy(0.7, ln.epsilon_start, ln.epsilon_end,
                                                     ln.epsilon_decay_fraction)


def test_hidden_numpy_is_zeros_then_a_copy_of_the_state_after_acting():
    cfg, actor = _actor("ms_sdrgn")
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=0)
    E, U, H = 2, cfg.env.num_uavs, actor.model.hidden_size
    first = actor.hidden_numpy(E, U)
    assert first.shape == (E, U, H) and first.dtype == np.float32 and not first.any()
    obs, info = env.reset(seed=3)
    actor.act(obs, info)
    after = actor.hidden_numpy(E, U)
    assert after.dtype == np.float32 and after.shape == (E, U, H) and after.any()
    assert np.array_equal(after, actor.hidden.numpy())
    after[...] = 5.0                                # a copy: the actor's state is untouched
    assert not np.array_equal(actor.hidden.numpy(), after)
    actor.reset()
    assert actor.hidden is None and not actor.hidden_numpy(E, U).any()
    _, feedforward = _actor("ms_sdrgn")
    cfg_gru = load_config("tiny", ["model.recurrent=false"])
    no_gru = NetworkActor(cfg_gru, build_model(cfg_gru.model, cfg_gru.env))
    assert no_gru.hidden_numpy(E, U) is None and feedforward.hidden_numpy(E, U) is not None


def test_load_weights_sets_the_weights_version_and_alpha():
    cfg, actor = _actor("ms_sdrgn")
    _, learner, _ = _trained("ms_sdrgn", updates=2)
    weights = learner.policy_weights()
    actor.load_weights(weights, version=7, alpha=0.25)
    assert actor.version == 7 and actor.alpha == 0.25
    for k, v in actor.model.state_dict().items():
        assert torch.equal(v, weights[k]), k
    actor.load_weights(weights, version=8)
    assert actor.version == 8 and actor.alpha == 0.25          # alpha kept when not given
    assert actor.alpha != cfg.learning.alpha_init


@pytest.mark.parametrize("kind", list(KINDS))
def test_the_target_network_gets_no_gradient_and_moves_only_at_a_sync(kind):
    cfg = load_config("tiny", KINDS[kind] + ["learning.batch_size=8",
                                             "learning.target_update_interval=3"])
    learner = make_learner(cfg)
    replay = _replay(cfg, getattr(learner.model, "hidden_size", 0))
    before = {k: v.clone() for k, v in learner.target.state_dict().items()}
    rng = np.random.default_rng(0)
    for update in (1, 2):
        learner.update(replay.sample(8, rng))
        assert all(p.grad is None for p in learner.target.parameters()), update
        assert not any(p.requires_grad for p in learner.target.parameters())
        _same(learner.target.state_dict(), before, f"target after update {update}")
    assert any(p.grad is not None for p in learner.model.parameters())    # the online one learns
    learner.update(replay.sample(8, rng))                                  # update 3: the sync
    _same(learner.target.state_dict(), learner.model.state_dict(), "target after the sync")
