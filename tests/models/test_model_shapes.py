"""Shapes, widths, dtypes and gradients of every model kind and ablation (DESIGN §2.1)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from sagmcs.config import load_config
from sagmcs.env import global_view, make_env
from sagmcs.env.physics import NUM_ACTIONS
from sagmcs.models import ABLATIONS, MAAC, agent_views, build_model, obs_to_torch

KINDS = ("ms_sdrgn", "dqn", "dgn", "maac")
TINY = load_config("tiny")


def random_input(env_cfg, batch: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    """Model input with random content of the right shapes and dtypes."""
    g = torch.Generator().manual_seed(seed)
    U, S, Ls = env_cfg.num_uavs, env_cfg.window, env_cfg.satellite_size
    adjacency = torch.rand(batch, U, U, generator=g) < 0.5
    return dict(local=torch.rand(batch, U, 3, S, S, generator=g),
                satellite=torch.rand(batch, 3, Ls, Ls, generator=g) * 3,
                satellite_cell=torch.randint(0, Ls, (batch, U, 2), generator=g),
                self=torch.rand(batch, U, env_cfg.self_dim, generator=g),
                adjacency=adjacency | adjacency.transpose(1, 2))


def model_for(kind: str = "ms_sdrgn", cfg=TINY, **overrides) -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(replace(cfg.model, kind=kind, **overrides), cfg.env)


def check_outputs(model, inp, batch: int, num_uavs: int) -> None:
    hidden = model.initial_hidden(batch, num_uavs)
    q, new_hidden = model(inp, hidden)
    assert q.shape == (batch, num_uavs, NUM_ACTIONS) and q.dtype == torch.float32
    assert torch.isfinite(q).all()
    if model.hidden_size:
        assert hidden.shape == new_hidden.shape == (batch, num_uavs, model.hidden_size)
        assert not hidden.any()
    else:
        assert hidden is None and new_hidden is None


@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_gives_q_for_every_agent(kind, shared):
    model = model_for(kind, shared_satellite=shared)
    check_outputs(model, random_input(TINY.env, batch=3), 3, TINY.env.num_uavs)
    assert model.hidden_size == (TINY.model.hidden if kind == "ms_sdrgn" else 0)


@pytest.mark.parametrize("name", ABLATIONS)
def test_every_ablation_gives_q_for_every_agent(name):
    model = model_for(**ABLATIONS[name])
    check_outputs(model, random_input(TINY.env, batch=3), 3, TINY.env.num_uavs)
    assert model.hidden_size == (0 if name == "-GRU" else TINY.model.hidden)
    assert len(model.gat) == {"-1GAT": 1, "-2GAT": 0}.get(name, 2)


def test_ablation_overrides_are_config_switches():
    assert ABLATIONS == {"-ms": {"multiscale": False}, "-1GAT": {"gat_layers": 1},
                         "-2GAT": {"gat_layers": 0}, "-GRU": {"recurrent": False},
                         "-Soft": {"soft": False}}
    # -Soft only changes learning: same architecture, same parameters.
    plain, soft_off = model_for(), model_for(**ABLATIONS["-Soft"])
    assert all(torch.equal(a, b) for a, b in zip(plain.state_dict().values(),
                                                 soft_off.state_dict().values()))
    # -ms: the local encoder loses its convs; the global one keeps them.
    no_ms = model_for(**ABLATIONS["-ms"])
    assert len(no_ms.encoder.local_net.convs) == 0 and len(no_ms.encoder.global_net.grid.convs)


def test_paper_preset_has_the_design_widths():
    cfg = load_config("paper")
    model = build_model(cfg.model, cfg.env)
    shapes = {name: tuple(p.shape) for name, p in model.named_parameters()}
    enc = "encoder."
    expected = {
        enc + "local_net.convs.0.weight": (16, 3, 3, 3),
        enc + "local_net.convs.2.weight": (32, 16, 3, 3),
        enc + "local_net.fcs.0.weight": (256, 32 * 14 * 14),
        enc + "local_net.fcs.2.weight": (128, 256),
        enc + "global_net.grid.convs.0.weight": (16, 3, 3, 3),
        enc + "global_net.grid.convs.2.weight": (32, 16, 3, 3),
        enc + "global_net.grid.convs.4.weight": (32, 32, 3, 3),
        enc + "global_net.grid.convs.6.weight": (64, 32, 3, 3),
        enc + "global_net.grid.convs.8.weight": (64, 64, 3, 3),
        enc + "global_net.grid.fcs.0.weight": (128, 64 * 5 * 5),
        enc + "self_net.0.weight": (64, 11),
        "gat.0.query.0.weight": (4 * 64, 128 + 128 + 64),
        "gat.0.key.0.weight": (4 * 64, 320),
        "gat.0.value.0.weight": (4 * 64, 320),
        "gat.0.out.0.weight": (256, 256),
        "gat.1.query.0.weight": (256, 256),
        "gat.1.out.0.weight": (256, 256),
        "memory.weight_ih": (3 * 256, 320 + 256 + 256),
        "memory.weight_hh": (3 * 256, 256),
        "q_head.weight": (17, 256),
    }
    assert {k: shapes.get(k) for k in expected} == expected
    strides = [c.stride[0] for c in model.encoder.global_net.grid.convs if hasattr(c, "stride")]
    assert strides == [1, 2, 1, 2, 2]
    check_outputs(model, random_input(cfg.env, batch=1), 1, cfg.env.num_uavs)


@pytest.mark.parametrize("window, sat", [(5, 8), (9, 12), (15, 20), (27, 40)])
def test_conv_sizes_work_for_small_and_large_grids(window, sat):
    cfg = load_config("tiny", ["env.scale=1.0", f"env.observation_radius={window // 2}",
                               f"env.satellite_size={sat}", "env.coverage_radius=1"])
    assert (cfg.env.window, cfg.env.satellite_size) == (window, sat)
    check_outputs(model_for(cfg=cfg), random_input(cfg.env, batch=1), 1, cfg.env.num_uavs)


@pytest.mark.parametrize("window", [5, 9, 27])
def test_local_first_stride_two_quarters_the_local_cnn(window):
    """model.local_first_stride=2: conv1 strides 2, so the first Linear sees (⌈S/4⌉)² positions
    instead of (⌈S/2⌉)², and every window cell still changes the encoding."""
    cfg = load_config("tiny", ["env.scale=1.0", f"env.observation_radius={window // 2}",
                               "env.coverage_radius=1"])
    plain, strided = model_for(cfg=cfg), model_for(cfg=cfg, local_first_stride=2)
    assert [c.stride[0] for c in strided.encoder.local_net.convs[::2]] == [2, 2]
    quarter, half = -(-window // 4), -(-window // 2)
    assert strided.encoder.local_net.fcs[0].in_features == 32 * quarter ** 2
    assert plain.encoder.local_net.fcs[0].in_features == 32 * half ** 2
    check_outputs(strided, random_input(cfg.env, batch=2), 2, cfg.env.num_uavs)
    local = torch.rand(4, 3, window, window, requires_grad=True)
    strided.encoder.local_net(local).sum().backward()
    assert (local.grad.abs().sum(1) > 0).all()      # no cell falls between the strides


@pytest.mark.parametrize("variant", [dict(kind=k) for k in KINDS]
                         + [dict(shared_satellite=True), dict(local_first_stride=2)]
                         + [dict(v) for v in ABLATIONS.values()])
def test_gradients_reach_every_parameter(variant):
    model = model_for(**variant)
    inp = random_input(TINY.env, batch=4)
    hidden = None if not model.hidden_size else torch.randn(4, TINY.env.num_uavs,
                                                             model.hidden_size)
    q, new_hidden = model(inp, hidden)
    loss = q.square().mean() + (0 if new_hidden is None else new_hidden.square().mean())
    if isinstance(model, MAAC):
        actions = torch.randint(0, NUM_ACTIONS, (4, TINY.env.num_uavs))
        loss = loss + model.critic(inp, actions).square().mean()
    loss.backward()
    dead = [name for name, p in model.named_parameters()
            if p.grad is None or not p.grad.abs().sum() > 0]
    assert not dead


@pytest.mark.parametrize("kind", KINDS)
def test_bf16_autocast_forward(kind):
    model = model_for(kind)
    inp = random_input(TINY.env, batch=2)
    hidden = model.initial_hidden(2, TINY.env.num_uavs)
    reference, _ = model(inp, hidden)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q, new_hidden = model(inp, hidden)
        if isinstance(model, MAAC):
            critic = model.critic(inp, torch.zeros(2, TINY.env.num_uavs, dtype=torch.long))
            assert critic.shape == q.shape and torch.isfinite(critic).all()
    assert q.dtype == torch.float32 and torch.isfinite(q).all()
    assert torch.allclose(q, reference, atol=0.05, rtol=0.05)
    if new_hidden is not None:
        assert new_hidden.dtype == torch.float32


def test_maac_critic_depends_on_the_other_agents_actions_only():
    model = model_for("maac")
    inp = random_input(TINY.env, batch=2)
    actions = torch.zeros(2, TINY.env.num_uavs, dtype=torch.long)
    q = model.critic(inp, actions)
    assert q.shape == (2, TINY.env.num_uavs, NUM_ACTIONS)
    changed = actions.clone()
    changed[:, 0] = 5
    q_changed = model.critic(inp, changed)
    assert torch.equal(q[:, 0], q_changed[:, 0])            # own action is not an input
    assert not torch.equal(q[:, 1:], q_changed[:, 1:])     # the others see agent 0's action
    # The critic is fully connected: the adjacency does not matter.
    inp2 = dict(inp, adjacency=torch.zeros_like(inp["adjacency"]))
    assert torch.equal(model.critic(inp2, actions), q)
    logits, hidden = model(inp)
    assert torch.equal(logits, model.actor(inp)) and hidden is None


def test_obs_to_torch_feeds_the_environment_into_every_kind():
    env = make_env(TINY, num_envs=2, seed=3)
    obs, info = env.reset()
    inp = obs_to_torch(obs, info["adjacency"])
    assert inp["local"].dtype == inp["satellite"].dtype == inp["self"].dtype == torch.float32
    assert inp["satellite_cell"].dtype == torch.int64 and inp["adjacency"].dtype == torch.bool
    assert inp["adjacency"].diagonal(dim1=1, dim2=2).all()
    for kind in KINDS:
        check_outputs(model_for(kind), inp, 2, TINY.env.num_uavs)


def test_agent_views_match_the_environment_global_view():
    env = make_env(TINY, num_envs=3, seed=1)
    obs, info = env.reset()
    for _ in range(6):       # past a satellite refresh so that snapshot cells differ from now
        obs, *_ = env.step(np.random.default_rng(0).integers(0, NUM_ACTIONS, (3, 4)))
    inp = obs_to_torch(obs, np.ones((3, 4, 4), bool))
    views = agent_views(inp["satellite"], inp["satellite_cell"])
    assert torch.equal(views, torch.from_numpy(global_view(obs)))


@pytest.mark.parametrize("kind", KINDS)
def test_battery_gated_self_feeds_need_times_self(kind):
    """The gated encoder's self input is [self, (1 − φ)·self]: its first layer has twice the
    inputs, and a model whose gated weights alone are non-zero sees φ·direction products."""
    plain, gated = model_for(kind), model_for(kind, battery_gated_self=True)
    check_outputs(gated, random_input(TINY.env, batch=2), 2, TINY.env.num_uavs)
    enc = gated.encoder if kind != "maac" else gated.actor_encoder
    plain_enc = plain.encoder if kind != "maac" else plain.actor_encoder
    D = TINY.env.self_dim
    assert enc.self_net[0].in_features == 2 * D and plain_enc.self_net[0].in_features == D
    with torch.no_grad():
        enc.self_net[0].weight[:, :D] = 0.0          # only the gated half remains
        own = torch.rand(1, 1, D)
        full, empty = own.clone(), own.clone()
        full[..., 4], empty[..., 4] = 1.0, 0.0
        as_input = lambda x: torch.cat([x, (1 - x[..., 4:5]) * x], -1)  # noqa: E731
        bias = enc.self_net[0].bias.expand(1, 1, -1)
        assert torch.equal(enc.self_net[0](as_input(full)), bias)        # full battery: no need
        assert not torch.allclose(enc.self_net[0](as_input(empty)), bias)
        inp = random_input(TINY.env, batch=1)
        inp["self"][..., 4] = 1.0
        before = enc(inp)
        inp["self"][..., 5:] += 0.5                   # station offsets move: invisible at φ = 1
        assert torch.allclose(enc(inp), before)


def test_nearest_station_features_point_at_the_nearest_station():
    from sagmcs.models.blocks import STATION_FEATURES, nearest_station_features
    # φ = 0.25, two stations: (+0.3, 0) and (0, −0.1) → the second is nearest
    own = torch.tensor([[0.5, 0.5, 0.0, 0.0, 0.25, 0.3, 0.0, 0.0, -0.1]])
    f = nearest_station_features(own)
    assert f.shape == (1, STATION_FEATURES)
    torch.testing.assert_close(f[0], torch.tensor([0.0, -1.0, 0.1, 0.0, -0.75]))
    at_station = own.clone()
    at_station[0, 7:] = 0.0                        # on top of a station: finite, no direction
    assert torch.isfinite(nearest_station_features(at_station)).all()
    batched = nearest_station_features(own.expand(2, 3, -1))
    assert batched.shape == (2, 3, STATION_FEATURES) and torch.equal(batched[1, 2], f[0])


@pytest.mark.parametrize("kind", KINDS)
def test_station_features_widen_the_self_encoder_only(kind):
    from sagmcs.models.blocks import STATION_FEATURES
    plain, wide = model_for(kind), model_for(kind, station_features=True)
    check_outputs(wide, random_input(TINY.env, batch=2), 2, TINY.env.num_uavs)
    enc = wide.encoder if kind != "maac" else wide.actor_encoder
    plain_enc = plain.encoder if kind != "maac" else plain.actor_encoder
    assert enc.self_net[0].in_features == plain_enc.self_net[0].in_features + STATION_FEATURES
    inp = random_input(TINY.env, batch=1)
    with torch.no_grad():
        before = enc(inp)
        inp["self"][..., 5:] *= -1.0                 # every station mirrored: the input changes
        assert not torch.allclose(enc(inp), before)
