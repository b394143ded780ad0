"""Exploration schedules and samplers."""

import numpy as np
import pytest

from sagmcs.learning import schedules


def test_soft_epsilon_decays_from_start_to_zero():
    values = [schedules.epsilon_soft(p, 0.9) for p in np.linspace(0, 1, 11)]
    assert values[0] == pytest.approx(0.9) and values[-1] == pytest.approx(0.0, abs=1e-12)
    assert all(a > b for a, b in zip(values, values[1:]))
    # exponential: the first tenth of training removes more than the last tenth
    assert values[0] - values[1] > 10 * (values[-2] - values[-1])


def test_soft_epsilon_decays_to_its_floor():
    values = [schedules.epsilon_soft(p, 0.9, 0.05) for p in np.linspace(0, 1, 11)]
    assert values[0] == pytest.approx(0.9) and values[-1] == pytest.approx(0.05)
    assert all(a > b > 0.05 for a, b in zip(values[:-2], values[1:-1]))


def test_greedy_epsilon_reaches_end_at_decay_fraction():
    assert schedules.epsilon_greedy(0.0, 0.9, 0.05, 0.6) == pytest.approx(0.9)
    assert schedules.epsilon_greedy(0.6, 0.9, 0.05, 0.6) == pytest.approx(0.05)
    assert schedules.epsilon_greedy(0.9, 0.9, 0.05, 0.6) == pytest.approx(0.05)
    assert 0.05 < schedules.epsilon_greedy(0.3, 0.9, 0.05, 0.6) < 0.9


def test_multinomial_sampler_follows_probabilities():
    rng = np.random.default_rng(0)
    probs = np.tile(np.array([0.7, 0.2, 0.1] + [0.0] * 14), (20000, 1))
    a = schedules.sample_epsilon_multinomial(probs, 0.0, rng)
    freq = np.bincount(a, minlength=17) / len(a)
    assert freq[:3] == pytest.approx([0.7, 0.2, 0.1], abs=0.015) and freq[3:].sum() == 0
    b = schedules.sample_epsilon_multinomial(probs, 1.0, rng)
    assert np.bincount(b, minlength=17).min() > 0  # uniform exploration reaches every action


def test_greedy_sampler():
    rng = np.random.default_rng(0)
    q = np.zeros((1000, 17))
    q[:, 5] = 1
    assert (schedules.sample_epsilon_greedy(q, 0.0, rng) == 5).all()
    frac = (schedules.sample_epsilon_greedy(q, 0.5, rng) != 5).mean()
    assert 0.4 < frac < 0.55  # ε·16/17 of the draws leave the greedy action


# --------------------------------------------------------------------------- station guide

from sagmcs.env import physics  # noqa: E402


def _self_obs(uav_xy, stations, battery, L=100.0):
    """A self observation (E, U, 5 + 2C) laid out as observe.self_view: x/L, y/L, v (2), φ,
    then (station − uav)/L for every station."""
    uav_xy = np.asarray(uav_xy, float)
    stations = np.asarray(stations, float)
    E, U = uav_xy.shape[:2]
    delta = (stations[:, None] - uav_xy[:, :, None]) / L
    return np.concatenate([uav_xy / L, np.zeros((E, U, 2)), np.asarray(battery, float)[..., None],
                           delta.reshape(E, U, -1)], -1).astype(np.float32)


def test_station_guide_off_when_below_is_zero():
    obs = _self_obs([[[10.0, 10.0]]], [[[50.0, 50.0]]], [[0.0]])
    assert schedules.station_guide(obs, 0.0) is None


def test_station_guide_points_at_the_nearest_station():
    rng = np.random.default_rng(0)
    E, U, C, L = 6, 8, 3, 100.0
    uav = rng.uniform(0, L, (E, U, 2))
    st = rng.uniform(0, L, (E, C, 2))
    battery = rng.uniform(0, 1, (E, U))
    guide = schedules.station_guide(_self_obs(uav, st, battery, L), 0.4)
    low = battery < 0.4
    assert low.any() and (~low).any()
    np.testing.assert_array_equal(guide[~low], -1)
    assert np.all((guide[low] >= 9) & (guide[low] <= 16))        # full thrust only
    d = st[:, None] - uav[:, :, None]                            # (E, U, C, 2)
    nearest = np.take_along_axis(d, ((d ** 2).sum(-1).argmin(-1))[..., None, None], 2)[:, :, 0]
    dist = np.sqrt((nearest ** 2).sum(-1))
    direction = physics.ACTION_DIRECTION[np.where(low, guide, 0)]  # (E, U, 2)
    cos = (direction * nearest).sum(-1) / dist
    # within the 22.5° sector of the true bearing, i.e. the best of the eight directions
    assert np.all(cos[low] >= np.cos(np.pi / 8) - 1e-6)
    all_cos = np.einsum("ka,eua->euk", physics.ACTION_DIRECTION[9:17], nearest) / dist[..., None]
    np.testing.assert_allclose(cos[low], all_cos.max(-1)[low], atol=1e-5)
    # a small step along the guided direction reduces the distance to that station
    step = uav + 0.5 * direction
    new = np.sqrt(((uav + nearest - step) ** 2).sum(-1))
    assert np.all(new[low] < dist[low])


def test_station_guide_hand_cases_and_nearest_of_several():
    """A UAV at (50, 50); (cos, sin) of kπ/4 act on (x, y) as physics.ACTION_DIRECTION."""
    cases = [  # stations (near first or last), expected action
        ([[60.0, 50.0], [20.0, 50.0]], 9),          # east (k = 0) beats the farther west one
        ([[20.0, 50.0], [60.0, 50.0]], 9),          # order of stations does not matter
        ([[50.0, 90.0], [50.0, 42.0]], 15),         # south: k = 6 (angle 3π/2, sin < 0 → −y)
        ([[10.0, 90.0], [40.0, 40.0]], 14),         # south-west: k = 5
        ([[80.0, 50.0], [55.0, 55.0], [50.0, 10.0]], 10),   # north-east: k = 1
        ([[30.0, 50.0], [80.0, 80.0]], 13),         # west: k = 4
    ]
    for stations, expected in cases:
        obs = _self_obs([[[50.0, 50.0]]], [stations], [[0.1]])
        g = schedules.station_guide(obs, 0.5)
        assert g.shape == (1, 1) and g[0, 0] == expected, (stations, g, expected)
        d = np.array(min(stations, key=lambda s: (s[0] - 50) ** 2 + (s[1] - 50) ** 2)) - 50.0
        assert physics.ACTION_DIRECTION[expected] @ d > 0


def test_station_guide_on_real_observations_flies_toward_a_station():
    """With the env's own self observation, one full-thrust step from rest along the guide moves
    every low-battery UAV that does not collide closer to its nearest station."""
    from sagmcs.env import make_env
    from sagmcs.env.reward import nearest_station
    env = make_env("small", num_envs=4, seed=3)
    obs, _ = env.reset()
    self_obs = obs["self"].copy()
    self_obs[..., 4] = 0.05                                      # everybody low
    guide = schedules.station_guide(self_obs, 0.3)
    assert guide.shape == (4, env.num_agents) and (guide >= 9).all()
    s, w = env.state, env.world
    xy, _, hit = physics.move(env.cfg, w.obstacle_grid, s.uav_xy, s.uav_v, guide)
    before = nearest_station(s.uav_xy, w.station_xy)
    after = nearest_station(xy, w.station_xy)
    far = before > 2.0
    ok = ~hit & far
    assert ok.sum() >= 0.75 * guide.size
    assert np.all(after[ok] < before[ok])
    # the opposite direction moves them away from that station: the guide's sign is right
    d0 = np.sqrt(((w.station_xy[:, None] - s.uav_xy[:, :, None]) ** 2).sum(-1))   # (E, U, C)
    k = d0.argmin(-1)[..., None]
    away = 9 + (guide - 9 + 4) % 8
    xy2, _, hit2 = physics.move(env.cfg, w.obstacle_grid, s.uav_xy, s.uav_v, away)
    d2 = np.sqrt(((w.station_xy[:, None] - xy2[:, :, None]) ** 2).sum(-1))
    ok2 = ok & ~hit2
    assert ok2.any()
    assert np.all(np.take_along_axis(d2, k, -1)[..., 0][ok2] > before[ok2])


def test_explore_with_guide_epsilon_one():
    rng = np.random.default_rng(1)
    N = 20000
    q = np.zeros((N, 17))
    q[:, 3] = 1.0
    guide = np.where(np.arange(N) % 2 == 0, 9 + (np.arange(N) // 2) % 8, -1)
    a = schedules.sample_epsilon_greedy(q, 1.0, rng, guide)
    g = guide >= 0
    np.testing.assert_array_equal(a[g], guide[g])
    freq = np.bincount(a[~g], minlength=17) / (~g).sum()
    assert freq == pytest.approx(np.full(17, 1 / 17), abs=0.012)    # uniform elsewhere
    probs = np.tile(np.eye(17)[3], (N, 1))
    b = schedules.sample_epsilon_multinomial(probs, 1.0, rng, guide)
    np.testing.assert_array_equal(b[g], guide[g])
    freq = np.bincount(b[~g], minlength=17) / (~g).sum()
    assert freq == pytest.approx(np.full(17, 1 / 17), abs=0.012)


def test_explore_with_guide_epsilon_zero_and_half():
    rng = np.random.default_rng(2)
    N = 20000
    q = np.zeros((N, 17))
    q[:, 3] = 1.0
    guide = np.full(N, 12)
    # ε = 0 ignores the guide
    np.testing.assert_array_equal(schedules.sample_epsilon_greedy(q, 0.0, rng, guide), 3)
    probs = np.tile(np.eye(17)[5], (N, 1))
    np.testing.assert_array_equal(schedules.sample_epsilon_multinomial(probs, 0.0, rng, guide), 5)
    # ε = 0.5: the guide replaces only the exploratory draws (about half), never the greedy ones
    a = schedules.sample_epsilon_greedy(q, 0.5, rng, guide)
    assert set(np.unique(a)) == {3, 12}
    assert (a == 12).mean() == pytest.approx(0.5, abs=0.02)
    # and the guide (−1 everywhere) changes nothing with the same generator state
    r1, r2 = np.random.default_rng(7), np.random.default_rng(7)
    np.testing.assert_array_equal(schedules.sample_epsilon_greedy(q, 0.3, r1, np.full(N, -1)),
                                  schedules.sample_epsilon_greedy(q, 0.3, r2))


@pytest.mark.parametrize("kind_overrides", [[], ["model.soft=false"]])
def test_network_actor_uses_station_guide(kind_overrides):
    """NetworkActor: with learning.explore_to_station_below > 0 and ε = 1 low-battery UAVs fly
    the guide; with ε = 0 (eval) or the option off they do not."""
    import torch

    from sagmcs.config import load_config
    from sagmcs.env.batched import SagMcsEnv
    from sagmcs.learning.actor import NetworkActor
    from sagmcs.models import build_model
    cfg = load_config("tiny", ["learning.explore_to_station_below=0.5", *kind_overrides])
    torch.manual_seed(0)
    model = build_model(cfg.model, cfg.env)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=64, seed=0)
    obs, info = env.reset()
    obs = dict(obs)
    obs["self"] = obs["self"].copy()
    low = np.zeros(obs["self"].shape[:2], bool)
    low[:, :2] = True
    obs["self"][..., 4] = np.where(low, 0.1, 0.9)
    guide = schedules.station_guide(obs["self"], 0.5)
    actor = NetworkActor(cfg, model, seed=0)
    actor.epsilon = 1.0
    a = actor.act(obs, info)
    np.testing.assert_array_equal(a[low], guide[low])
    assert len(np.unique(a[~low])) > 8                            # uniform for the others
    off = NetworkActor(load_config("tiny", kind_overrides), model, seed=0)
    off.epsilon = 1.0
    b = off.act(obs, info)
    assert (b[low] != guide[low]).mean() > 0.5
    # eval (ε = 0): the same actions as without the option
    c = NetworkActor(cfg, model, seed=0, mode="eval").act(obs, info)
    d = NetworkActor(load_config("tiny", kind_overrides), model, seed=0, mode="eval").act(obs, info)
    np.testing.assert_array_equal(c, d)


# ---------------------------------------------------------------- cases the mutation run found

def test_epsilon_schedules_clamp_and_fall_back_to_linear():
    assert schedules.epsilon_soft(1.5, 0.9, 0.1) == pytest.approx(0.1)
    assert schedules.epsilon_soft(-1.0, 0.9, 0.1) == pytest.approx(0.9)
    # a zero end (or start) cannot decay exponentially: linear instead
    assert schedules.epsilon_greedy(0.25, 0.8, 0.0, 0.5) == pytest.approx(0.4)
    assert schedules.epsilon_greedy(0.25, 0.0, 0.8, 0.5) == pytest.approx(0.4)
    assert schedules.epsilon_greedy(0.25, 0.8, 0.2, 0.5) == pytest.approx(0.8 * 0.25 ** 0.5)


def test_multinomial_sampling_is_per_row_for_batched_unnormalised_probs():
    """Rows of a (E, U, A) batch are sampled from their own distribution, whatever its total."""
    rng = np.random.default_rng(0)
    E, U, A = 3, 4, 17
    chosen = rng.integers(0, A, (E, U))
    probs = np.zeros((E, U, A))
    probs[np.arange(E)[:, None], np.arange(U)[None], chosen] = 2.5      # one-hot, sums to 2.5
    for _ in range(5):
        assert np.array_equal(schedules.sample_epsilon_multinomial(probs, 0.0, rng), chosen)
    last = np.zeros((E, U, A))
    last[..., -1] = 1.0
    assert (schedules.sample_epsilon_multinomial(last, 0.0, rng) == A - 1).all()


def test_station_guide_is_strictly_below_the_threshold():
    own = np.array([[[0.5, 0.5, 0.0, 0.0, 0.3, 0.1, 0.0]]])
    assert schedules.station_guide(own, 0.3)[0, 0] == -1
    own[..., 4] = 0.29
    assert schedules.station_guide(own, 0.3)[0, 0] == 9          # full thrust along +x
