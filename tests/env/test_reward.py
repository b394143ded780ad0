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
