"""The learner's use of n-step batches and its Q/TD statistics."""

import numpy as np
import torch

from sagmcs.config import load_config
from sagmcs.env.batched import SagMcsEnv
from sagmcs.learning import losses
from sagmcs.learning.learner import _discount, _q_stats, make_learner
from sagmcs.replay import CompactReplay, EpisodeCollector


def test_discount_is_per_sample_for_n_step_batches():
    assert _discount({}, 0.9) == 0.9
    d = _discount({"discount": np.array([0.9, 0.81], np.float32)}, 0.9)
    assert d.shape == (2, 1)
    r, v = torch.zeros(2, 3), torch.ones(2, 3, 17)
    y = losses.max_q_target(r, v, d, torch.zeros(2, dtype=torch.bool))
    assert torch.allclose(y[0], torch.full((3,), 0.9)) and torch.allclose(y[1], torch.full((3,), 0.81))


def test_q_stats_td_error_is_of_the_taken_action():
    q = torch.tensor([[[1.0, 5.0], [2.0, 0.0]]])
    actions = torch.tensor([[1, 0]])
    y = torch.tensor([[4.0, 4.0]])
    s = _q_stats(q, actions, y)
    assert s["td_abs_mean"] == 1.5 and s["td_abs_max"] == 2.0 and s["q_max_mean"] == 3.5
    assert s["target_mean"] == 4.0


def test_update_reports_finite_statistics_for_n_step_batches():
    cfg = load_config("tiny", ["learning.n_step=4", "learning.batch_size=8"])
    learner = make_learner(cfg)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=0)
    H = learner.model.hidden_size
    obs, info = env.reset(seed=1)
    col = EpisodeCollector(env, H)
    col.start(info, np.zeros((2, 4, H), np.float32))
    rng = np.random.default_rng(0)
    for _ in range(cfg.env.episode_length):
        a = rng.integers(0, 17, (2, 4))
        obs, r, _, _, info = env.step(a)
        col.add(a, r, info, np.zeros((2, 4, H), np.float32))
    replay = CompactReplay(cfg.env, 200, H)
    for ep in col.finish(0):
        replay.add(ep)
    batch = replay.sample(8, rng, cfg.learning.n_step, cfg.learning.gamma)
    assert "discount" in batch and np.all(batch["discount"] <= cfg.learning.gamma ** 1 + 1e-6)
    stats = learner.update(batch)
    for key in ("loss", "q_mean", "q_std", "q_max_mean", "target_mean", "td_abs_mean", "td_abs_max"):
        assert np.isfinite(stats[key]), key
