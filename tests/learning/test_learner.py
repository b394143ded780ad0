"""The learner's use of n-step batches and its Q/TD statistics; which target and temperature
each kind of learner uses (soft-Q for ms-SDRGN, max-Q for DQN, DGN and the -Soft ablation)."""

import copy
import math

import numpy as np
import pytest
import torch

from sagmcs.config import load_config
from sagmcs.env.batched import SagMcsEnv
from sagmcs.learning import losses
from sagmcs.learning.learner import _discount, _q_stats, _tensors, make_learner
from sagmcs.models import ABLATIONS
from sagmcs.replay import CompactReplay, EpisodeCollector


def test_discount_is_per_sample_for_n_step_batches():
    assert _discount({}, 0.9) == 0.9
    d = _discount({"discount": np.array([0.9, 0.81], np.float32)}, 0.9)
    assert d.shape == (2, 1)
    r, v = torch.zeros(2, 3), torch.ones(2, 3, 17)
    y = losses.max_q_target(r, v, d, torch.zeros(2, dtype=torch.bool))
    assert torch.allclose(y[0], torch.full((3,), 0.9)) and torch.allclose(y[1], torch.full((3,), 0.81))


def test_q_stats_td_error_is_of_the_taken_action():
    q = torch.tensor([[[1.0, 5.0], [2.0, 3.0]]])      # max over actions 5, 3 (over agents 2, 5)
    actions = torch.tensor([[1, 0]])
    y = torch.tensor([[4.0, 4.0]])
    s = _q_stats(q, actions, y)
    assert s["td_abs_mean"] == 1.5 and s["td_abs_max"] == 2.0 and s["q_max_mean"] == 4.0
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


# ------------------------------------------------------------------ soft-Q versus max-Q learners

#: name → (--set overrides, whether the learner is a soft-Q one)
VARIANTS = {"ms_sdrgn": ([], True), "dqn": (["model.kind=dqn"], False),
            "dgn": (["model.kind=dgn"], False),
            **{name: ([f"model.{k}={str(v).lower()}" for k, v in over.items()], "soft" not in over)
               for name, over in ABLATIONS.items()}}
MAX_Q = [name for name, (_, soft) in VARIANTS.items() if not soft]


def _replay(cfg, hidden_size, seed=1):
    """A replay holding one random-action episode batch of ``cfg``'s env."""
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=0)
    obs, info = env.reset(seed=seed)
    col = EpisodeCollector(env, hidden_size)
    hidden = np.zeros((2, cfg.env.num_uavs, hidden_size), np.float32) if hidden_size else None
    col.start(info, hidden)
    rng = np.random.default_rng(seed)
    for _ in range(cfg.env.episode_length):
        a = rng.integers(0, 17, (2, cfg.env.num_uavs))
        obs, r, _, _, info = env.step(a)
        col.add(a, r, info, hidden)
    replay = CompactReplay(cfg.env, 200, hidden_size)
    for ep in col.finish(0):
        replay.add(ep)
    return replay


def three_updates(cfg, batch_size: int = 32):
    """All parameters (flat) and the losses after three updates of a fresh, seeded learner."""
    torch.manual_seed(0)
    learner = make_learner(cfg)
    replay = _replay(cfg, learner.model.hidden_size)
    rng = np.random.default_rng(0)
    losses = [learner.update(replay.sample(batch_size, rng))["loss"] for _ in range(3)]
    return torch.cat([p.detach().flatten() for p in learner.model.parameters()]), losses


def _learner_and_replay(name, *extra):
    cfg = load_config("tiny", VARIANTS[name][0] + ["learning.batch_size=8", *extra])
    learner = make_learner(cfg)
    return cfg, learner, _replay(cfg, getattr(learner.model, "hidden_size", 0))


def test_max_q_variants_are_the_expected_ones():
    assert sorted(MAX_Q) == ["-Soft", "dgn", "dqn"]


@pytest.mark.parametrize("name", list(VARIANTS))
def test_the_learner_uses_the_target_of_its_kind(name):
    """The update's target is r·scale + γ·max_a Q'(o′, a) for DQN, DGN and -Soft, and
    r·scale + γ·α·logsumexp(Q'(o′)/α) for ms-SDRGN and its other ablations; the loss is the
    squared TD error of the taken actions against that target."""
    cfg, learner, replay = _learner_and_replay(name)
    soft = VARIANTS[name][1]
    assert learner.soft is soft
    batch = replay.sample(8, np.random.default_rng(0))
    inp, hidden, next_inp, next_hidden, actions, rewards, done = _tensors(batch)
    rewards = rewards * cfg.learning.reward_scale
    with torch.no_grad():
        q, _ = copy.deepcopy(learner.model)(inp, hidden)
        next_q, _ = copy.deepcopy(learner.target)(next_inp, next_hidden)
    alpha, gamma = learner.temperature, cfg.learning.gamma
    y_max = losses.max_q_target(rewards, next_q, gamma, done)
    y_soft = losses.soft_q_target(rewards, next_q, alpha, gamma, done)
    assert float((y_soft - y_max).mean()) > 1e-2          # the two targets are told apart
    y = y_soft if soft else y_max
    stats = learner.update(batch)
    assert stats["target_mean"] == pytest.approx(float(y.mean()), rel=1e-5, abs=1e-6)
    assert stats["target_mean"] != pytest.approx(float((y_max if soft else y_soft).mean()),
                                                 rel=1e-3, abs=1e-3)
    assert stats["loss"] == pytest.approx(float(losses.q_loss(q, actions, y)), rel=1e-5, abs=1e-7)


@pytest.mark.parametrize("name", list(VARIANTS) + ["maac"])
def test_alpha_is_fixed_without_soft_q_and_learned_with_it(name):
    """Over several updates α does not move by a bit for max-Q learners (and MAAC, whose entropy
    weight is fixed), and moves for soft-Q ones; every reported statistic is finite."""
    if name == "maac":
        cfg = load_config("tiny", ["model.kind=maac", "learning.batch_size=8"])
        learner, soft = make_learner(cfg), False
        replay = _replay(cfg, 0)
    else:
        cfg, learner, replay = _learner_and_replay(name)
        soft = VARIANTS[name][1]
    alpha0 = learner.temperature               # alpha_init (as float32 for the Q learners)
    assert alpha0 == pytest.approx(cfg.learning.alpha_init)
    rng = np.random.default_rng(0)
    alphas = []
    for _ in range(5):
        stats = learner.update(replay.sample(8, rng))
        for key, value in stats.items():
            assert math.isfinite(value), (key, value)
        alphas.append(stats["alpha"])
        assert stats["alpha"] == learner.temperature
    if soft:
        assert all(a != alpha0 for a in alphas) and len(set(alphas)) == len(alphas), alphas
        assert learner.alpha_optimizer.state_dict()["state"]
    else:
        assert alphas == [alpha0] * 5 and learner.temperature == alpha0
        if name != "maac":
            assert torch.equal(learner.alpha.detach(), torch.tensor(float(alpha0)))
            assert not learner.alpha_optimizer.state_dict()["state"]   # never stepped


def test_optimizer_is_fused_and_stays_fused_after_loading_an_old_state():
    import torch

    from sagmcs.learning.learner import adam, load_optimizer
    params = [torch.nn.Parameter(torch.ones(3))]
    old = torch.optim.Adam(params, lr=1e-3)                  # a state written before fused Adam
    params[0].grad = torch.ones(3)
    old.step()
    new = adam(params, 1e-3)
    load_optimizer(new, old.state_dict())
    assert new.param_groups[0]["fused"] is True
    assert torch.equal(new.state[params[0]]["exp_avg"], old.state[params[0]]["exp_avg"])
    new.step()                                               # the fused kernel runs on it


def test_learner_device_choice():
    import torch

    from sagmcs.config import ConfigError, load_config
    from sagmcs.learning.learner import learner_device
    assert learner_device("cpu").type == "cpu"
    assert learner_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no GPU"):
            learner_device("cuda")
    with pytest.raises(ConfigError, match="learning.device"):
        load_config("tiny", ["learning.device=tpu"])


@pytest.mark.skipif(not __import__("torch").cuda.is_available(),
                    reason="no CUDA GPU on this machine (the learner's GPU path runs where one is)")
@pytest.mark.parametrize("kind", ["ms_sdrgn", "maac"])
def test_cuda_learner_updates_and_hands_cpu_weights_to_the_actors(kind):
    import torch

    from sagmcs.bench import _sample_batch_source
    from sagmcs.config import load_config
    from sagmcs.learning.learner import make_learner
    cfg = load_config("tiny", [f"model.kind={kind}", "learning.device=cuda",
                               "learning.precision=bf16"])
    learner = make_learner(cfg)
    replay = _sample_batch_source(cfg, getattr(learner.model, "hidden_size", 0), episodes=2)
    stats = learner.update(replay.sample(cfg.learning.batch_size, 0))
    assert next(learner.model.parameters()).is_cuda and np.isfinite(stats["loss"])
    assert all(t.device.type == "cpu" for t in learner.policy_weights().values())
    state = learner.state_dict()
    fresh = make_learner(cfg)
    fresh.load_state_dict(state)
    assert torch.equal(next(fresh.model.parameters()), next(learner.model.parameters()))


@pytest.mark.parametrize("native, expected", [(False, "fp32"), (True, "bf16")])
def test_auto_precision_is_bf16_only_where_the_cpu_has_it(monkeypatch, native, expected):
    from sagmcs.learning.learner import resolve_precision
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: native)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    cpu = torch.device("cpu")
    assert resolve_precision("auto", cpu) == expected
    assert resolve_precision("fp32", cpu) == "fp32"
    assert make_learner(load_config("tiny", ["learning.precision=auto"])).precision == expected
    assert load_config("small").learning.precision == "auto"


def test_explicit_bf16_without_hardware_is_refused_in_one_line(monkeypatch):
    from sagmcs.config import ConfigError
    from sagmcs.learning.learner import resolve_precision
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    with pytest.raises(ConfigError, match=r"^learning.precision=bf16: this CPU .* no bf16 "
                                          r"arithmetic .*; use auto \(fp32 here\) or fp32$"):
        resolve_precision("bf16", torch.device("cpu"))
    with pytest.raises(ConfigError):
        make_learner(load_config("tiny", ["learning.precision=bf16"]))
