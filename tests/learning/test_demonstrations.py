"""Learning from demonstrations: the acting split, the demo replay, the batch mix and DQfD's
margin loss (sagmcs/learning/demonstrations.py, losses.margin_loss, QLearner)."""

import numpy as np
import pytest
import torch

from sagmcs.config import ConfigError, load_config
from sagmcs.env.batched import SagMcsEnv
from sagmcs.learning import losses
from sagmcs.learning.demonstrations import Demonstrations, demo_env_count
from sagmcs.learning.learner import make_learner
from sagmcs.policies import GreedyPolicy
from sagmcs.replay import CompactReplay, EpisodeCollector, concat_batches


@pytest.mark.parametrize("envs, fraction, expected", [
    (4, 0.0, 0), (4, 0.25, 1), (4, 0.5, 2), (4, 0.05, 1), (8, 0.25, 2), (4, 0.99, 3), (1, 0.5, 0)])
def test_demo_env_count(envs, fraction, expected):
    assert demo_env_count(envs, fraction) == expected


def test_margin_loss_is_zero_once_the_expert_leads_by_the_margin():
    q = torch.tensor([[[2.0, 1.0, 0.5], [0.0, 1.0, 0.2]]])       # (B=1, U=2, A=3)
    expert = torch.tensor([[0, 0]])
    both = torch.ones(1, 2, dtype=torch.bool)
    # UAV 0: expert leads by 1.0 ≥ margin 0.8 → 0; UAV 1: max(0, 1 + 0.8, 0.2 + 0.8) − 0 = 1.8
    assert losses.margin_loss(q, expert, 0.8, both).item() == pytest.approx(0.9)
    first = torch.tensor([[True, False]])
    assert losses.margin_loss(q, expert, 0.8, first).item() == pytest.approx(0.0)
    assert losses.margin_loss(q, expert, 0.8, ~first).item() == pytest.approx(1.8)
    assert losses.margin_loss(q, expert, 0.8, torch.zeros(1, 2, dtype=torch.bool)).item() == 0.0


def test_margin_loss_gradient_raises_the_expert_action():
    q = torch.zeros(1, 1, 4, requires_grad=True)
    losses.margin_loss(q, torch.tensor([[2]]), 1.0, torch.ones(1, 1, dtype=torch.bool)).backward()
    assert q.grad[0, 0, 2] < 0                     # gradient descent raises Q(s, a_E)
    assert (q.grad[0, 0, [0, 1, 3]] >= 0).all()


def _filled(cfg, episodes=1, seed=1):
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=0)
    H = cfg.model.hidden if cfg.model.recurrent else 0
    replay = CompactReplay(cfg.env, 400, H)
    rng = np.random.default_rng(seed)
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i)
        col = EpisodeCollector(env, H)
        hidden = np.zeros((2, env.num_agents, H), np.float32) if H else None
        col.start(info, hidden)
        for _ in range(cfg.env.episode_length):
            a = rng.integers(0, 17, (2, env.num_agents))
            obs, r, _, _, info = env.step(a)
            col.add(a, r, info, hidden)
        for ep in col.finish(0):
            replay.add(ep)
    return replay


def test_concat_batches_keeps_rows_in_order_and_none_as_none():
    cfg = load_config("tiny", ["model.recurrent=false"])
    replay = _filled(cfg)
    a, b = replay.sample(3, 0), replay.sample(5, 1)
    both = concat_batches([a, b])
    assert both["hidden"] is None
    np.testing.assert_array_equal(both["actions"], np.concatenate([a["actions"], b["actions"]]))
    for key in a["obs"]:
        np.testing.assert_array_equal(both["obs"][key][3:], b["obs"][key])
        assert both["next_obs"][key].shape[0] == 8


def test_demonstrations_override_only_the_demo_envs_with_greedy_actions():
    cfg = load_config("tiny", ["learning.demo_fraction=0.5"])
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=4, seed=0)
    demo = Demonstrations(cfg, env, cfg.model.hidden)
    assert demo.enabled and demo.num_demo_envs == 2
    obs, info = env.reset(seed=3)
    mine = np.full((4, env.num_agents), 16)
    acted = demo.override(mine, obs, info)
    np.testing.assert_array_equal(acted[:2], GreedyPolicy(env).act(obs, info)[:2])
    np.testing.assert_array_equal(acted[2:], mine[2:])
    np.testing.assert_array_equal(mine, 16)        # the caller's array is not written to


def test_sample_mixes_the_configured_share_and_marks_it():
    cfg = load_config("tiny", ["learning.demo_fraction=0.25"])
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=4, seed=0)
    demo = Demonstrations(cfg, env, cfg.model.hidden)
    assert demo.replay.capacity == round(cfg.replay.capacity * 0.25)
    theirs = _filled(cfg, seed=50)
    demo.replay = theirs
    ours = _filled(cfg, seed=7)
    batch = demo.sample(ours, 32, np.random.default_rng(0))
    assert batch["demo"].tolist() == [False] * 24 + [True] * 8
    assert batch["actions"].shape[0] == 32 and batch["hidden"].shape[0] == 32


def test_split_keeps_the_demonstrations_in_their_own_replay():
    cfg = load_config("tiny", ["learning.demo_fraction=0.5", "env.episode_length=5"])
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=0)
    H = cfg.model.hidden
    demo = Demonstrations(cfg, env, H)
    obs, info = env.reset(seed=3)
    col = EpisodeCollector(env, H)
    col.start(info, np.zeros((2, env.num_agents, H), np.float32))
    for _ in range(5):
        a = demo.override(np.zeros((2, env.num_agents), np.int64), obs, info)
        obs, r, _, _, info = env.step(a)
        col.add(a, r, info, np.zeros((2, env.num_agents, H), np.float32))
    own, theirs = demo.split(col.finish(0))
    assert len(own) == len(theirs) == 1 and len(demo.replay) == 5
    assert (own[0].actions == 0).all() and not (theirs[0].actions == 0).all()


def _demo_batch(cfg, demo_rows):
    replay = _filled(cfg)
    batch = replay.sample(8, 0)
    batch["demo"] = np.arange(8) < demo_rows
    return batch


def test_learner_adds_the_margin_only_on_demonstrated_rows():
    cfg = load_config("tiny", ["learning.demo_margin=5.0"])
    learner = make_learner(cfg)
    stats = learner.update(_demo_batch(cfg, demo_rows=4))
    assert stats["demo_margin_loss"] > 0          # a fresh network does not lead by 5 anywhere
    assert stats["loss"] == pytest.approx(stats["td_loss"] + stats["demo_margin_loss"], rel=1e-5)
    stats = make_learner(cfg).update(_demo_batch(cfg, demo_rows=0))
    assert stats["demo_margin_loss"] == 0.0
    plain = make_learner(load_config("tiny")).update(_demo_batch(cfg, demo_rows=4))
    assert "demo_margin_loss" not in plain


def test_learner_margin_respects_the_battery_threshold():
    cfg = load_config("tiny", ["learning.demo_margin=5.0", "learning.demo_margin_below=0.01"])
    batch = _demo_batch(cfg, demo_rows=8)
    assert (batch["obs"]["self"][..., 4] >= 0.01).all()     # fresh batteries: nothing below 1 %
    assert make_learner(cfg).update(batch)["demo_margin_loss"] == 0.0


def test_many_margin_updates_make_the_expert_action_the_argmax():
    cfg = load_config("tiny", ["learning.demo_margin=0.5", "learning.lr=3e-3"])
    torch.manual_seed(0)               # the initial weights: not whatever an earlier test left
    learner = make_learner(cfg)
    batch = _demo_batch(cfg, demo_rows=8)
    for _ in range(300):               # 150 left 0.875–0.97 of the 32 UAV-steps, by the seed
        learner.update(batch)
    from sagmcs.learning.learner import _tensors
    inp, hidden, *_ = _tensors(batch)
    with torch.no_grad():
        q, _ = learner.model(inp, hidden)
    agree = (q.argmax(-1).numpy() == batch["actions"]).mean()
    assert agree >= 0.95, agree


@pytest.mark.parametrize("override, field", [
    ("learning.demo_fraction=1.0", "learning.demo_fraction"),
    ("learning.demo_fraction=-0.1", "learning.demo_fraction"),
    ("learning.demo_margin=-1", "learning.demo_margin"),
    ("learning.demo_margin_below=1.5", "learning.demo_margin_below"),
])
def test_bad_demo_settings_are_refused(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_config("tiny", [override])


def test_margin_is_refused_for_maac():
    with pytest.raises(ConfigError, match=r"learning\.demo_margin"):
        load_config("tiny", ["model.kind=maac", "learning.demo_margin=0.5"])


def test_demo_rows_and_readiness():
    """The demo share of a batch, and learning waits until the demo replay can supply it."""
    tiny = load_config("tiny")
    off = Demonstrations(tiny, SagMcsEnv(tiny.env, tiny.reward, num_envs=4, seed=0), 32)
    assert (off.enabled, off.policy, off.replay) == (False, None, None)
    assert off.demo_rows(64) == 0 and off.ready(64)
    cfg = load_config("tiny", ["learning.demo_fraction=0.25", "env.episode_length=5"])
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=4, seed=0)
    demo = Demonstrations(cfg, env, cfg.model.hidden)
    assert demo.demo_rows(64) == 16 and demo.demo_rows(2) == 1
    assert not demo.ready(64)
    demo.replay = _filled(load_config("tiny", ["env.episode_length=8"]))   # 16 stored steps
    assert len(demo.replay) == 16 and demo.ready(64) and not demo.ready(68)


def test_sample_passes_rng_n_step_and_gamma_to_both_replays():
    cfg = load_config("tiny", ["learning.demo_fraction=0.25"])
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=4, seed=0)
    demo = Demonstrations(cfg, env, cfg.model.hidden)
    demo.replay = _filled(cfg, seed=50)
    ours = _filled(cfg, seed=7)
    a = demo.sample(ours, 16, np.random.default_rng(3), n_step=3, gamma=0.5)
    b = demo.sample(ours, 16, np.random.default_rng(3), n_step=3, gamma=0.5)
    np.testing.assert_array_equal(a["actions"], b["actions"])          # the caller's rng decides
    steps = np.minimum(3, cfg.env.episode_length - a["t"])
    np.testing.assert_allclose(a["discount"], 0.5 ** steps)            # every row is 3-step, γ 0.5


def test_wrapped_policy_flies_demo_envs_greedily_and_keeps_the_networks_hidden_state():
    """wrap(): the demo envs' rows are greedy's, the other rows the policy's own; reset and
    hidden_numpy pass through to the policy (stored hidden states stay the network's)."""
    from sagmcs.learning.actor import NetworkActor
    from sagmcs.models import build_model
    cfg = load_config("tiny", ["learning.demo_fraction=0.5"])
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=4, seed=0)
    actor = NetworkActor(cfg, build_model(cfg.model, cfg.env), seed=0, mode="eval")
    demo = Demonstrations(cfg, env, actor.model.hidden_size)
    assert demo.num_demo_envs == 2
    wrapped = demo.wrap(actor)
    assert wrapped is not actor
    start = wrapped.hidden_numpy(4, cfg.env.num_uavs)          # before acting: zeros, (E, U, H)
    assert start.shape == (4, cfg.env.num_uavs, actor.model.hidden_size) and not start.any()
    obs, info = env.reset(seed=5)
    twin = NetworkActor(cfg, build_model(cfg.model, cfg.env), seed=0, mode="eval")
    twin.model.load_state_dict(actor.model.state_dict())
    actions = wrapped.act(obs, info)
    own = twin.act(obs, info)
    assert np.array_equal(actions[:2], GreedyPolicy(env).act(obs, info)[:2])
    assert np.array_equal(actions[2:], own[2:])
    h = wrapped.hidden_numpy(4, cfg.env.num_uavs)
    assert np.array_equal(h, actor.hidden_numpy(4, cfg.env.num_uavs)) and h.any()
    wrapped.reset()
    assert actor.hidden is None
    off = Demonstrations(load_config("tiny"), env, actor.model.hidden_size)
    assert off.wrap(actor) is actor
