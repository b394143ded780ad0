"""How the learners wire a batch into their networks and losses: dtypes and keys of the batch
tensors, the recurrent states used, the MAAC update's gradient, the reported statistics, the
optimisers' learning rates, the demonstration mask's thresholds and the device/precision choice.
Each test kills mutants that survived `make mutation` (docs/testing.md)."""

import copy
import warnings

import numpy as np
import pytest
import torch

from sagmcs.config import load_config
from sagmcs.learning import losses
from sagmcs.learning.learner import (GRAD_CLIP, MaacLearner, QLearner, _autocast, _tensors,
                                     learner_device, make_learner, native_bf16,
                                     resolve_precision)
from tests.learning.test_learner import _replay


def _setup(*overrides, kind="ms_sdrgn", seed=0):
    cfg = load_config("tiny", [f"model.kind={kind}", "learning.batch_size=8", *overrides])
    torch.manual_seed(seed)
    learner = make_learner(cfg)
    replay = _replay(cfg, getattr(learner.model, "hidden_size", 0))
    return cfg, learner, replay.sample(8, np.random.default_rng(seed))


def test_make_learner_picks_the_learner_of_the_kind():
    for kind in ("ms_sdrgn", "dqn", "dgn"):
        assert type(make_learner(load_config("tiny", [f"model.kind={kind}"]))) is QLearner
    assert type(make_learner(load_config("tiny", ["model.kind=maac"]))) is MaacLearner


def test_batch_tensors_get_the_loss_dtypes_and_the_right_hidden_states():
    _, learner, batch = _setup()
    batch = dict(batch)
    rng = np.random.default_rng(3)
    batch["actions"] = batch["actions"].astype(np.int8)
    batch["rewards"] = batch["rewards"].astype(np.float64)
    batch["done"] = batch["done"].astype(np.uint8)
    batch["hidden"] = rng.normal(size=batch["hidden"].shape).astype(np.float32)
    batch["next_hidden"] = rng.normal(size=batch["next_hidden"].shape).astype(np.float32)
    inp, hidden, next_inp, next_hidden, actions, rewards, done = _tensors(batch)
    assert actions.dtype == torch.long and rewards.dtype == torch.float32
    assert done.dtype == torch.bool
    assert np.array_equal(hidden.numpy(), batch["hidden"])
    assert np.array_equal(next_hidden.numpy(), batch["next_hidden"])
    assert set(inp) == set(next_inp)


def test_n_step_discount_is_float32():
    from sagmcs.learning.learner import _discount
    assert _discount({"discount": np.array([0.9, 0.5])}, 0.9).dtype == torch.float32


@pytest.mark.parametrize("key", ["hidden", "next_hidden"])
def test_the_update_uses_the_stored_recurrent_state(key):
    """The online network starts from the stored hidden state, the target from the stored
    next hidden state: changing either changes the loss of the same batch."""
    _, learner, batch = _setup()
    assert learner.model.hidden_size > 0
    other = dict(batch)
    other[key] = np.random.default_rng(5).normal(size=batch[key].shape).astype(np.float32)
    state = copy.deepcopy(learner.state_dict())
    first = learner.update(batch)["loss"]
    learner.load_state_dict(state)
    assert learner.update(other)["loss"] != pytest.approx(first, rel=1e-6)


def test_q_learner_reports_the_policy_entropy_and_gradient_norm():
    """entropy = mean H(softmax(Q/α)) of the online Q before the update; grad_norm > 0."""
    _, learner, batch = _setup()
    inp, hidden, *_ = _tensors(batch)
    alpha = learner.temperature
    with torch.no_grad():
        q, _ = learner.model(inp, hidden)
    stats = learner.update(batch)
    assert stats["entropy"] == pytest.approx(float(losses.entropy(q / alpha).mean()), rel=1e-5)
    assert stats["grad_norm"] > 0


def test_maac_gradient_is_that_of_critic_plus_actor_loss_with_scaled_rewards():
    """One MAAC update's (clipped) gradient equals the gradient of critic loss + actor loss,
    recomputed from the public losses with the same sampled actions and reward_scale."""
    cfg, learner, batch = _setup("learning.reward_scale=0.3", kind="maac")
    model, target = copy.deepcopy(learner.model), copy.deepcopy(learner.target)
    grads = []
    step = learner.optimizer.step
    learner.optimizer.step = lambda: (grads.extend(p.grad.clone() for p in
                                                   learner.model.parameters()), step())[1]
    torch.manual_seed(11)
    stats = learner.update(batch)

    torch.manual_seed(11)
    inp, _, next_inp, _, actions, rewards, done = _tensors(batch)
    with torch.no_grad():
        next_logits = target.actor(next_inp)
        next_actions = torch.distributions.Categorical(logits=next_logits).sample()
        next_q = target.critic(next_inp, next_actions)
    y = losses.maac_critic_target(rewards * 0.3, next_q, next_logits, next_actions,
                                  learner.temperature, cfg.learning.gamma, done)
    q_all, logits = model.critic(inp, actions), model.actor(inp)
    critic = losses.q_loss(q_all, actions, y)
    policy_actions = torch.distributions.Categorical(logits=logits.detach()).sample()
    with torch.no_grad():
        q_policy = model.critic(inp, policy_actions)
    actor = losses.maac_actor_loss(logits, q_policy, policy_actions, learner.temperature)
    (critic + actor).backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), GRAD_CLIP)
    assert stats["loss"] == pytest.approx(float(critic.detach()), rel=1e-5)
    assert stats["actor_loss"] == pytest.approx(float(actor.detach()), rel=1e-5, abs=1e-7)
    assert stats["entropy"] == pytest.approx(float(losses.entropy(logits.detach()).mean()), rel=1e-5)
    assert stats["grad_norm"] > 0
    expected = [p.grad for p in model.parameters()]
    assert len(grads) == len(expected)
    for got, want in zip(grads, expected):
        assert torch.allclose(got, want, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("kind", ["ms_sdrgn", "maac"])
def test_optimisers_use_the_configured_learning_rates(kind):
    learner = make_learner(load_config("tiny", [f"model.kind={kind}", "learning.lr=2e-4",
                                                "learning.alpha_lr=5e-4"]))
    assert [g["lr"] for g in learner.optimizer.param_groups] == [2e-4]
    if kind != "maac":
        assert [g["lr"] for g in learner.alpha_optimizer.param_groups] == [5e-4]


@pytest.fixture
def bf16_anywhere(monkeypatch):
    """bf16 accepted on any CPU: where it is not native (an AVX2-only CPU) it runs emulated, on
    the plain conv's bf16 path; what these tests check is the wiring, not the speed."""
    if not native_bf16(torch.device("cpu")):
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True)


@pytest.mark.parametrize("kind", ["ms_sdrgn", "maac"])
def test_bf16_reaches_every_network_call_of_both_learners(kind, bf16_anywhere):
    losses_by_precision = {}
    for name in ("fp32", "bf16"):
        _, learner, batch = _setup(f"learning.precision={name}", kind=kind)
        assert learner.precision == name
        torch.manual_seed(1)
        stats = learner.update(batch)
        losses_by_precision[name] = (stats["loss"], stats.get("actor_loss"))
    assert losses_by_precision["fp32"][0] != losses_by_precision["bf16"][0]
    if kind == "maac":        # the actor's forward and the policy critic run under autocast too
        assert losses_by_precision["fp32"][1] != losses_by_precision["bf16"][1]


@pytest.mark.parametrize("kind, nets", [("ms_sdrgn", ("model", "target")),
                                        ("maac", ("model.actor", "model.critic", "target.actor",
                                                  "target.critic"))])
def test_every_network_call_of_an_update_runs_under_autocast_in_bf16(kind, nets, bf16_anywhere):
    _, learner, batch = _setup("learning.precision=bf16", kind=kind)
    calls = []

    def record(name, fn):
        def wrapped(*args, **kwargs):
            calls.append((name, torch.is_autocast_enabled("cpu")))
            return fn(*args, **kwargs)
        return wrapped

    for name in nets:
        owner, _, method = name.partition(".")
        net = getattr(learner, owner)
        if method:           # MAAC's actor and critic are methods of one module
            setattr(net, method, record(name, getattr(net, method)))
        else:
            net.register_forward_pre_hook(lambda m, args, name=name: calls.append(
                (name, torch.is_autocast_enabled("cpu"))))
    learner.update(batch)
    assert {name for name, _ in calls} == set(nets)
    assert all(enabled for _, enabled in calls), calls


def test_autocast_is_bf16_on_every_device():
    assert _autocast("bf16", torch.device("cpu")).fast_dtype == torch.bfloat16
    with warnings.catch_warnings():     # constructing a CUDA autocast without a GPU warns
        warnings.simplefilter("ignore")
        assert _autocast("bf16", torch.device("cuda")).fast_dtype == torch.bfloat16
    assert not _autocast("fp32", torch.device("cpu"))._enabled


def test_fp32_never_warns_and_auto_asks_the_gpu_on_cuda(monkeypatch):
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_precision("fp32", torch.device("cpu")) == "fp32"
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: True)
    assert native_bf16(torch.device("cuda")) and not native_bf16(torch.device("cpu"))
    assert resolve_precision("auto", torch.device("cuda")) == "bf16"


def test_auto_device_is_cuda_when_torch_sees_a_gpu(monkeypatch):
    assert learner_device("auto") == torch.device("cpu") or torch.cuda.is_available()
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert learner_device("auto") == torch.device("cuda")


def _margin(learner, battery, below, demo=(True,)):
    """The demonstration margin loss of a batch whose UAV u has Q(expert) = u/2 (so its margin
    term is 2 − u/2) and the given batteries: which entries it averages shows the mask."""
    learner.cfg = load_config("tiny", ["learning.demo_margin=1.0",
                                       f"learning.demo_margin_below={below}"])
    battery = np.asarray(battery, np.float32)
    B, U = battery.shape
    q = torch.zeros(B, U, 17)
    q[..., 0] = 1.0
    q[..., 1] = torch.arange(U) / 2.0
    inp = {"self": torch.zeros(B, U, 8)}
    inp["self"][..., 4] = torch.from_numpy(battery)
    actions = torch.ones(B, U, dtype=torch.long)
    return float(learner._demo_margin({"demo": np.array(demo)}, inp, q, actions))


def test_demo_margin_mask_thresholds():
    """Below < 1: only demonstrated UAV-steps with battery strictly below it; below = 1: every
    demonstrated step, a full battery (exactly 1.0) included."""
    _, learner, _ = _setup()
    battery = [[1.0, 0.5, 0.3, 0.1]]                  # terms 2, 1.5, 1, 0.5
    assert _margin(learner, battery, 1.0) == pytest.approx(1.25)
    assert _margin(learner, battery, 0.3) == pytest.approx(0.5)
    assert _margin(learner, battery * 2, 1.0, demo=(False, True)) == pytest.approx(1.25)
    assert _margin(learner, [[1.0, 0.5, 0.3, 0.1], [0.0] * 4], 0.3,
                   demo=(True, False)) == pytest.approx(0.5)


@pytest.mark.parametrize("kind", ["ms_sdrgn", "maac"])
def test_learning_rates_fall_linearly_with_progress_to_the_final_fraction(kind):
    learner = make_learner(load_config("tiny", [f"model.kind={kind}", "learning.lr=2e-4",
                                                "learning.alpha_lr=5e-4",
                                                "learning.lr_final_fraction=0.1"]))
    optimisers = [(learner.optimizer, 2e-4)] + ([] if kind == "maac" else
                                                [(learner.alpha_optimizer, 5e-4)])
    for progress, scale in ((0.0, 1.0), (0.5, 0.55), (1.0, 0.1), (1.7, 0.1)):
        learner.set_progress(progress)
        for optimizer, lr in optimisers:
            assert [g["lr"] for g in optimizer.param_groups] == [pytest.approx(lr * scale)]
    constant = make_learner(load_config("tiny", [f"model.kind={kind}", "learning.lr=2e-4"]))
    constant.set_progress(0.9)
    assert [g["lr"] for g in constant.optimizer.param_groups] == [pytest.approx(2e-4)]


def test_the_learning_rate_drop_multiplies_the_anneal_from_its_share_of_training_on():
    learner = make_learner(load_config("tiny", ["learning.lr=2e-4", "learning.alpha_lr=5e-4",
                                                "learning.lr_final_fraction=0.1",
                                                "learning.lr_drop_at=0.8",
                                                "learning.lr_drop_factor=0.05"]))
    for progress, scale in ((0.0, 1.0), (0.5, 0.55), (0.79, 1 - 0.9 * 0.79), (0.8, 0.28 * 0.05),
                            (1.0, 0.1 * 0.05)):
        learner.set_progress(progress)
        for optimizer, lr in ((learner.optimizer, 2e-4), (learner.alpha_optimizer, 5e-4)):
            assert [g["lr"] for g in optimizer.param_groups] == [pytest.approx(lr * scale)]
