"""Coverage and every reward term (DESIGN §1.6) against hand computation.

Implementation choices checked here:
- coverage uses distance <= R_cov (boundary included) and is empty for an inactive UAV (φ = 0 at the
  start of the step);
- r_swarm sums the distinct PoIs covered by u's one-hop neighbours (u's own PoIs included when a
  neighbour also covers them), divided by n_u; a dropped link hides that neighbour;
- r_charge = −min_c dist/(√2·L) + 2·charging; r_energy = 1/e;
- active: r = ((r_self + r_swarm)·ε + r_charge·(1 − ε))·r_energy − p; drained: r_charge − 1 − p.
"""

from __future__ import annotations

import numpy as np
import pytest

from sagmcs.config import load_config
from sagmcs.env.reward import coverage, nearest_station, reward

DATA = np.array([[1.0, 2.0, 3.0, 4.0, 5.0]])       # (E=1, K=5)


def _rcfg(*overrides):
    return load_config("paper", list(overrides)).reward


def _call(cov, links=None, dist=None, charging=None, energy=None, eps=None, active=None,
          collision=None, data=DATA, cfg=None, L=200):
    cov = np.asarray(cov, dtype=bool)[None]
    U = cov.shape[1]
    links = np.eye(U, dtype=bool)[None] if links is None else np.asarray(links, bool)[None]
    z = lambda x, fill: np.full((1, U), fill) if x is None else np.asarray(x)[None]  # noqa: E731
    return reward(cfg or _rcfg(), cov, data, links, z(dist, 10.0).astype(float), L,
                  z(charging, False).astype(bool), z(energy, 1.0).astype(float),
                  z(eps, 1.0).astype(float), z(active, True).astype(bool),
                  z(collision, False).astype(bool))


# --------------------------------------------------------------------------- coverage

def test_coverage_radius_boundary_and_inactive():
    uav = np.array([[[0.0, 0.0], [50.0, 50.0]]])
    poi = np.array([[[10.0, 0.0], [6.0, 8.0], [10.0, 1e-6], [55.0, 50.0], [0.0, 0.0]]])
    cov = coverage(uav, np.array([[True, True]]), poi, 10.0)
    np.testing.assert_array_equal(cov[0], [[True, True, False, False, True],
                                           [False, False, False, True, False]])
    cov = coverage(uav, np.array([[True, False]]), poi, 10.0)
    np.testing.assert_array_equal(cov[0, 1], False)
    np.testing.assert_array_equal(cov[0, 0], [True, True, False, False, True])


def test_nearest_station():
    uav = np.array([[[0.0, 0.0], [100.0, 100.0]]])
    st = np.array([[[3.0, 4.0], [100.0, 90.0], [200.0, 200.0]]])
    np.testing.assert_allclose(nearest_station(uav, st), [[5.0, 10.0]])


# --------------------------------------------------------------------------- r_self

def test_r_self_alone_shared_mixed_none():
    cov = [[1, 1, 0, 0, 0],    # 0: PoIs 0, 1 alone → 0.4·(1 + 2)
           [0, 0, 1, 0, 0],    # 1: PoI 2 shared with 2 → 0
           [0, 0, 1, 1, 0],    # 2: PoI 2 shared, PoI 3 alone → 0.4·4
           [0, 0, 0, 0, 0]]    # 3: nothing → −1
    t = _call(cov)
    np.testing.assert_allclose(t.r_self[0], [0.4 * 3.0, 0.0, 0.4 * 4.0, -1.0])


def test_r_self_uses_config_coefficients():
    cfg = _rcfg("reward.eta_self=1.5", "reward.no_cover_penalty=-3.0")
    t = _call([[0, 0, 0, 0, 1], [0, 0, 0, 0, 0]], cfg=cfg)
    np.testing.assert_allclose(t.r_self[0], [1.5 * 5.0, -3.0])


def test_r_self_of_inactive_uav_does_not_share():
    """A drained UAV covers nothing (coverage is masked), so its PoIs count as alone for others."""
    uav = np.array([[[10.0, 10.0], [11.0, 10.0]]])
    poi = np.array([[[10.5, 10.0]]])
    cov = coverage(uav, np.array([[True, False]]), poi, 10.0)
    t = reward(_rcfg(), cov, np.array([[2.0]]), np.ones((1, 2, 2), bool), np.ones((1, 2)), 200,
               np.zeros((1, 2), bool), np.ones((1, 2)), np.ones((1, 2)), np.array([[True, False]]),
               np.zeros((1, 2), bool))
    assert t.r_self[0, 0] == pytest.approx(0.4 * 2.0)


# --------------------------------------------------------------------------- r_swarm

def test_r_swarm_distinct_pois_over_neighbour_count():
    cov = [[1, 0, 0, 0, 0],    # 0
           [1, 1, 0, 0, 0],    # 1
           [0, 1, 0, 1, 0],    # 2
           [0, 0, 0, 0, 1]]    # 3: not linked to 0
    links = np.eye(4, dtype=bool)
    for i, j in ((0, 1), (0, 2), (2, 3)):
        links[i, j] = links[j, i] = True
    t = _call(cov, links=links)
    # 0: neighbours {1, 2} cover {0, 1, 3} → 0.04/2·(1 + 2 + 4)
    # 1: neighbour {0} covers {0} → 0.04·1
    # 2: neighbours {0, 3} cover {0, 4} → 0.04/2·(1 + 5)
    # 3: neighbour {2} covers {1, 3} → 0.04·(2 + 4)
    np.testing.assert_allclose(t.r_swarm[0], [0.02 * 7, 0.04 * 1, 0.02 * 6, 0.04 * 6])


def test_r_swarm_zero_without_neighbours_and_neighbours_covering_nothing():
    cov = [[1, 1, 1, 1, 1], [1, 1, 1, 1, 1], [0, 0, 0, 0, 0]]
    t = _call(cov)                                  # identity adjacency
    np.testing.assert_array_equal(t.r_swarm[0], 0.0)
    links = np.ones((3, 3), bool)
    links[0, 1] = links[1, 0] = False
    t = _call([[1, 0, 0, 0, 0], [0, 1, 0, 0, 0], [0, 0, 0, 0, 0]], links=links)
    # 0 and 1 have one neighbour (2) covering nothing → 0; 2 has two covering {0, 1} → 0.02·3
    np.testing.assert_allclose(t.r_swarm[0], [0.0, 0.0, 0.02 * 3])


def test_r_swarm_coefficient_from_config():
    cfg = _rcfg("reward.eta_swarm=0.5")
    links = np.ones((2, 2), bool)
    t = _call([[0, 0, 0, 0, 0], [0, 0, 1, 1, 0]], links=links, cfg=cfg)
    np.testing.assert_allclose(t.r_swarm[0], [0.5 * 7.0, 0.0])


# --------------------------------------------------------------------------- r_charge, r_energy

def test_r_charge_distance_and_bonus():
    L = 200
    dist = [0.0, 10.0, 100.0, 3.0]
    t = _call(np.zeros((4, 5)), dist=dist, charging=[True, False, False, True], L=L)
    expected = -np.array(dist) / (np.sqrt(2) * L) + np.array([2.0, 0, 0, 2.0])
    np.testing.assert_allclose(t.r_charge[0], expected)
    # θ ∈ [0, 1]: the diagonal of the map gives −1.
    t = _call(np.zeros((1, 5)), dist=[np.sqrt(2) * L], L=L)
    assert t.r_charge[0, 0] == pytest.approx(-1.0)
    cfg = _rcfg("reward.charge_bonus=0.5")
    t = _call(np.zeros((1, 5)), dist=[0.0], charging=[True], cfg=cfg)
    assert t.r_charge[0, 0] == pytest.approx(0.5)


def test_r_energy_is_inverse_energy():
    t = _call(np.zeros((3, 5)), energy=[1.0, 0.633, 0.82])
    np.testing.assert_allclose(t.r_energy[0], [1.0, 1 / 0.633, 1 / 0.82])


# --------------------------------------------------------------------------- totals

def test_total_active_formula():
    cov = [[1, 1, 0, 0, 0], [0, 1, 1, 0, 0], [0, 0, 0, 0, 0]]
    links = np.ones((3, 3), bool)
    dist = [20.0, 5.0, 60.0]
    charging = [False, True, False]
    energy = [0.7, 1.0, 0.82]
    eps = [0.9, 0.4, 0.1]
    collision = [False, False, True]
    t = _call(cov, links=links, dist=dist, charging=charging, energy=energy, eps=eps,
              collision=collision)
    L = 200
    r_self = np.array([0.4 * 1.0, 0.4 * 3.0, -1.0])
    r_swarm = np.array([0.02 * (2 + 3), 0.02 * (1 + 2), 0.02 * (1 + 2 + 3)])
    r_charge = -np.array(dist) / (np.sqrt(2) * L) + 2.0 * np.array(charging)
    e = np.array(eps)
    expected = ((r_self + r_swarm) * e + r_charge * (1 - e)) / np.array(energy) - np.array(collision)
    np.testing.assert_allclose(t.r_self[0], r_self)
    np.testing.assert_allclose(t.r_swarm[0], r_swarm)
    np.testing.assert_allclose(t.total[0], expected)


def test_total_drained_formula_and_collision_penalty():
    dist = [20.0, 20.0, 0.0, 0.0]
    charging = [False, False, True, True]
    collision = [False, True, False, True]
    t = _call(np.zeros((4, 5)), dist=dist, charging=charging, collision=collision,
              active=[False] * 4, energy=[0.7] * 4, eps=[0.0] * 4)
    r_charge = -np.array(dist) / (np.sqrt(2) * 200) + 2.0 * np.array(charging)
    np.testing.assert_allclose(t.total[0], r_charge - 1.0 - np.array(collision))


def test_collision_penalty_and_drained_penalty_from_config():
    cfg = _rcfg("reward.collision_penalty=0.25", "reward.drained_penalty=3.0")
    t = _call(np.zeros((2, 5)), active=[True, False], collision=[True, True], eps=[1.0, 0.0],
              dist=[0.0, 0.0], cfg=cfg)
    assert t.total[0, 0] == pytest.approx(-1.0 - 0.25)           # r_self = −1, ε = 1, e = 1
    assert t.total[0, 1] == pytest.approx(0.0 - 3.0 - 0.25)


def test_epsilon_extremes():
    """ε = 1: pure coverage terms; ε = 0: pure station guidance; both scaled by 1/e."""
    cov = [[1, 0, 0, 0, 0]]
    t1 = _call(cov, eps=[1.0], energy=[0.5], dist=[30.0])
    assert t1.total[0, 0] == pytest.approx(0.4 * 1.0 / 0.5)
    t0 = _call(cov, eps=[0.0], energy=[0.5], dist=[30.0])
    assert t0.total[0, 0] == pytest.approx(-30.0 / (np.sqrt(2) * 200) / 0.5)


def test_batched_envs_are_independent():
    cov = np.zeros((2, 2, 3), bool)
    cov[0, 0, 0] = cov[0, 1, 0] = True             # env 0: shared PoI
    cov[1, 0, 0] = True                            # env 1: alone
    data = np.array([[2.0, 1.0, 1.0], [2.0, 1.0, 1.0]])
    links = np.ones((2, 2, 2), bool)
    ones = np.ones((2, 2))
    t = reward(_rcfg(), cov, data, links, ones, 200, np.zeros((2, 2), bool), ones, ones,
               np.ones((2, 2), bool), np.zeros((2, 2), bool))
    np.testing.assert_allclose(t.r_self, [[0.0, 0.0], [0.8, -1.0]])
    np.testing.assert_allclose(t.r_swarm, [[0.08, 0.08], [0.0, 0.08]])


# --------------------------------------------------------------------------- energy_factor

def test_energy_factor_positive_scales_only_positive_live_reward():
    """energy_factor=positive: 1/e multiplies the mixed live reward only where it is > 0; the
    collision penalty and the drained branch are unchanged; "all" (the default) scales every
    live reward."""
    L = 200
    cov = np.zeros((6, 5))
    cov[0, 0] = 1                                  # 0: PoI 0 alone, ε = 1 → mixed 0.4 > 0
    energy = [0.5, 0.5, 0.5, 0.5, 0.8, 0.5]
    eps = [1.0, 1.0, 0.0, 0.0, 1.0, 0.0]
    dist = [10.0, 10.0, 30.0, 0.0, 10.0, 20.0]
    charging = [False, False, False, True, False, False]
    collision = [False, False, False, False, True, False]
    active = [True, True, True, True, True, False]
    kw = dict(dist=dist, charging=charging, energy=energy, eps=eps, collision=collision,
              active=active, L=L)
    t_all = _call(cov, **kw)
    t_pos = _call(cov, cfg=_rcfg("reward.energy_factor=positive"), **kw)
    r_charge = -np.array(dist) / (np.sqrt(2) * L) + 2.0 * np.array(charging)
    mixed = np.array([0.4, -1.0, r_charge[2], r_charge[3], -1.0, np.nan])
    e = np.array(energy)
    pen = np.array(collision, float)
    expected_all = mixed / e - pen
    expected_pos = np.where(mixed > 0, mixed / e, mixed) - pen
    drained = r_charge[5] - 1.0
    expected_all[5] = expected_pos[5] = drained
    np.testing.assert_allclose(t_all.total[0], expected_all)
    np.testing.assert_allclose(t_pos.total[0], expected_pos)
    # hand values of the cases that differ: an uncovering UAV hovering at e = 0.5
    assert t_all.total[0, 1] == pytest.approx(-2.0)
    assert t_pos.total[0, 1] == pytest.approx(-1.0)
    assert t_pos.total[0, 4] == pytest.approx(-1.0 - 1.0)           # penalty not scaled either
    assert t_pos.total[0, 3] == pytest.approx(2.0 / 0.5)             # positive charge bonus scaled
    assert t_pos.total[0, 0] == pytest.approx(0.4 / 0.5)
    # the terms themselves do not depend on the factor
    np.testing.assert_allclose(t_pos.r_energy, t_all.r_energy)
    np.testing.assert_allclose(t_pos.r_charge, t_all.r_charge)


def test_energy_factor_positive_never_rewards_more_than_all_for_negative_mixed():
    """With e < 1 (1/e > 1) "positive" makes negative live rewards milder, never harsher."""
    rng = np.random.default_rng(3)
    U = 8
    cov = rng.random((U, 5)) < 0.2
    energy = rng.uniform(0.6, 0.95, U)
    eps = rng.uniform(0, 1, U)
    dist = rng.uniform(0, 100, U)
    t_all = _call(cov, energy=energy, eps=eps, dist=dist)
    t_pos = _call(cov, energy=energy, eps=eps, dist=dist, cfg=_rcfg("reward.energy_factor=positive"))
    neg = t_all.total[0] < 0
    pos = ~neg
    assert neg.any() and pos.any()
    assert np.all(t_pos.total[0][neg] > t_all.total[0][neg])
    np.testing.assert_allclose(t_pos.total[0][pos], t_all.total[0][pos])


# --------------------------------------------------------------------------- shaping potential

def _shaping_rcfg(w_b, w_s, need_threshold=0.5):
    from dataclasses import replace
    return replace(_rcfg(), battery_potential=w_b, station_potential=w_s,
                   need_threshold=need_threshold)


def test_shaping_potential_hand_values():
    """Φ = −w_b·(1 − φ) − w_s·need(φ)·θ, θ = dist/(√2·L), need = clip(1 − φ/threshold, 0, 1)."""
    from sagmcs.env.reward import shaping_potential
    L = 100
    diag = np.sqrt(2) * L
    battery = np.array([[1.0, 0.5, 0.25, 0.0, 0.1, 0.6]])
    dist = np.array([[30.0, 50.0, diag / 2, diag, 0.0, diag]])
    phi = shaping_potential(_shaping_rcfg(2.0, 3.0), battery, dist, L)
    # φ=1: 0; φ=0.5 (need 0): −2·0.5; φ=0.25, θ=0.5: −2·0.75 − 3·0.5·0.5; φ=0, θ=1: −2 − 3;
    # φ=0.1 at a station: −2·0.9; φ=0.6 above the threshold: −2·0.4 whatever θ
    np.testing.assert_allclose(phi, [[0.0, -1.0, -2.25, -5.0, -1.8, -0.8]])
    # the threshold moves where the station term starts: at 1.0, need(0.25) = 0.75
    phi = shaping_potential(_shaping_rcfg(2.0, 3.0, need_threshold=1.0), battery, dist, L)
    np.testing.assert_allclose(phi, [[0.0, -1.0 - 3.0 * 0.5 * 50.0 / diag, -1.5 - 3 * 0.75 * 0.5,
                                      -5.0, -1.8, -0.8 - 3.0 * 0.4]])
    # each weight alone
    np.testing.assert_allclose(shaping_potential(_shaping_rcfg(0.0, 3.0), battery, dist, L),
                               [[0.0, 0.0, -0.75, -3.0, 0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(shaping_potential(_shaping_rcfg(2.0, 0.0), battery, dist, L),
                               [[0.0, -1.0, -1.5, -2.0, -1.8, -0.8]])
    # the map size normalises the distance
    phi = shaping_potential(_shaping_rcfg(0.0, 1.0), np.array([[0.0]]), np.array([[50.0]]), 50)
    assert phi[0, 0] == pytest.approx(-1.0 / np.sqrt(2))


def test_shaping_potential_is_monotone_and_off_by_default():
    from sagmcs.env.reward import shaping_enabled, shaping_potential
    L = 100
    b = np.linspace(0, 1, 11)[None]
    phi = shaping_potential(_shaping_rcfg(1.0, 1.0), b, np.full((1, 11), 40.0), L)
    assert np.all(np.diff(phi[0]) > 0)              # more charge → higher potential
    assert phi[0, -1] == 0.0 and np.all(phi <= 0.0)
    d = np.linspace(0, 100, 11)[None]
    phi = shaping_potential(_shaping_rcfg(1.0, 1.0), np.full((1, 11), 0.2), d, L)
    assert np.all(np.diff(phi[0]) < 0)              # closer to a station → higher potential
    assert not shaping_enabled(_rcfg())
    assert shaping_enabled(_shaping_rcfg(0.5, 0.0)) and shaping_enabled(_shaping_rcfg(0.0, 0.5))
    np.testing.assert_array_equal(
        shaping_potential(_rcfg(), np.full((1, 3), 0.1), np.full((1, 3), 40.0), L), 0.0)


def test_reward_terms_learning_is_total_plus_shaping():
    from dataclasses import replace
    t = _call([[1, 0, 0, 0, 0], [0, 0, 0, 0, 0]])
    assert t.shaping is None
    np.testing.assert_array_equal(t.learning, t.total)
    f = np.array([[0.5, -2.0]])
    shaped = replace(t, shaping=f)
    np.testing.assert_allclose(shaped.learning, t.total + f)
    np.testing.assert_array_equal(shaped.total, t.total)


# --------------------------------------------------------------------------- shaping in the env

SHAPING = ["learning.gamma=0.95", "reward.battery_potential=20", "reward.station_potential=5",
           "reward.shaping_discount=0.95"]


def _my_potential(rcfg, env):
    """Φ of the env's current state, recomputed from state and world."""
    s, L = env.state, env.cfg.map_size
    dist = nearest_station(s.uav_xy, env.world.station_xy)
    need = np.clip(1.0 - s.battery / rcfg.need_threshold, 0.0, 1.0)
    return -rcfg.battery_potential * (1.0 - s.battery) - rcfg.station_potential * need * dist / (
        np.sqrt(2.0) * L)


def _greedy_episode(overrides, num_envs=3, seed=7):
    from sagmcs.env.batched import SagMcsEnv
    from sagmcs.policies import make_policy
    cfg = load_config("small", overrides)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=seed)
    policy = make_policy("greedy", env, seed=0)
    obs, info = env.reset()
    out = {"reward": [], "total": [], "shaping": [], "phi": [_my_potential(cfg.reward, env)],
           "charged": []}
    truncated = np.zeros(num_envs, bool)
    while not truncated.all():
        before = env.state.battery.copy()
        obs, r, _, truncated, info = env.step(policy.act(obs, info))
        out["reward"].append(r)
        out["total"].append(env.last_terms.total)
        out["shaping"].append(env.last_terms.shaping)
        out["phi"].append(_my_potential(cfg.reward, env))
        # a charging UAV whose battery after consumption was below 1 (Φ must see φ = 1)
        out["charged"].append(info["charging"] & (before < 1.0))
        np.testing.assert_array_equal(info["battery"], env.state.battery)
    out["final"] = info["final_metrics"]
    out["cfg"] = cfg
    return out


@pytest.fixture(scope="module")
def shaped_runs():
    # the small preset shapes by default: "off" turns both potentials off explicitly
    return (_greedy_episode(["reward.battery_potential=0", "reward.station_potential=0"]),
            _greedy_episode(SHAPING))


def test_env_shaping_leaves_task_reward_unchanged(shaped_runs):
    off, on = shaped_runs
    assert all(s is None for s in off["shaping"])
    for t in range(len(off["reward"])):
        # off: the step reward is the task reward
        np.testing.assert_array_equal(off["reward"][t], off["total"][t])
        # (a) the same trajectory with shaping on has the same task reward ...
        np.testing.assert_allclose(on["total"][t], off["reward"][t], rtol=0, atol=1e-12)
        # ... and the step reward is the task reward plus F
        np.testing.assert_allclose(on["reward"][t], on["total"][t] + on["shaping"][t], atol=1e-12)
    F = np.stack(on["shaping"])
    assert np.abs(F).max() > 0.1                     # shaping did something
    assert not np.allclose(np.stack(on["reward"]), np.stack(off["reward"]))


def test_env_shaping_is_gamma_phi_next_minus_phi(shaped_runs):
    """F_t = γ·Φ(s_{t+1}) − Φ(s_t), Φ of the post-move position and the post-charge battery;
    Σ_t γ^t F_t telescopes to γ^T Φ_T − Φ_0 per UAV."""
    _, on = shaped_runs
    gamma = on["cfg"].learning.gamma
    assert on["cfg"].reward.shaping_discount == gamma
    phi = np.stack(on["phi"])                        # (T + 1, E, U)
    F = np.stack(on["shaping"])                      # (T, E, U)
    T = F.shape[0]
    assert T == on["cfg"].env.episode_length
    # the episode visits stations with a partly spent battery: Φ(s') must use φ = 1 there
    assert np.stack(on["charged"]).any()
    np.testing.assert_allclose(F, gamma * phi[1:] - phi[:-1], atol=1e-9)
    np.testing.assert_allclose(phi[0], 0.0)          # full batteries at reset
    disc = gamma ** np.arange(T)
    telescoped = (disc[:, None, None] * F).sum(0)
    np.testing.assert_allclose(telescoped, gamma ** T * phi[-1] - phi[0], atol=1e-8)
    assert np.abs(phi[1:]).max() > 1.0               # the potential is not trivially 0
    # arriving at a station with a spent battery is rewarded by the shaping
    charged = np.stack(on["charged"])
    assert (F[charged] > 0).all()


def test_env_final_metrics_reward_excludes_shaping(shaped_runs):
    off, on = shaped_runs
    task = np.stack(on["total"]).sum((0, 2))         # (E,)
    learned = np.stack(on["reward"]).sum((0, 2))
    np.testing.assert_allclose(on["final"]["reward"], task)
    np.testing.assert_allclose(on["final"]["reward"], off["final"]["reward"])
    assert np.all(np.abs(learned - task) > 1e-3)
    # the shaping diagnostic is the mean F per UAV-step; 0 without shaping
    F = np.stack(on["shaping"])
    np.testing.assert_allclose(on["final"]["shaping"], F.sum((0, 2)) / (F.shape[0] * F.shape[2]))
    np.testing.assert_array_equal(off["final"]["shaping"], 0.0)
