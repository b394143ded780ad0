"""Hypothesis property tests over random rollouts of the tiny and small presets.

Each example draws a preset, a world seed, a number of envs, a dropout probability and a policy
(uniform random actions, or "sticky" full-thrust actions held for several steps, which drives UAVs
into obstacles and map edges), then runs a whole episode and checks every step:
- no UAV ends a step in an obstacle cell or outside [0, L)²; a collided UAV kept its position and
  has v' = 0;
- battery φ ∈ [0, 1];
- the adjacency is symmetric with unit diagonal and no edge longer than R_comm;
- fairness ∈ [1/K, 1] once anything was covered (0 before);
- at the end, the metrics recomputed from the per-step info (covered, energy) and rewards equal
  info["final_metrics"].
Observations are also checked against the brute-force reference rasteriser at a few steps.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sagmcs.env import SagMcsEnv
from sagmcs.env.metrics import METRIC_NAMES

SETTINGS = settings(max_examples=15, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def _policy(kind, rng, E, U, t, held):
    if kind == "uniform":
        return rng.integers(0, 17, (E, U))
    if t % 6 == 0:
        held[...] = rng.integers(9, 17, (E, U))
    return held


@SETTINGS
@given(preset=st.sampled_from(["tiny", "small"]), seed=st.integers(0, 2**31 - 1),
       num_envs=st.integers(1, 3), dropout=st.sampled_from([0.0, 0.5, 1.0]),
       policy=st.sampled_from(["uniform", "sticky"]))
def test_rollout_invariants(helpers, preset, seed, num_envs, dropout, policy):
    cfg = helpers.config(preset, comm_dropout=dropout)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=seed)
    c = cfg.env
    L, K, U = c.map_size, c.num_pois, c.num_uavs
    obs, info = env.reset()
    rng = np.random.default_rng(seed)
    held = np.zeros((num_envs, U), dtype=np.int64)
    covered, energies, rewards = [], [], []
    grid = env.world.obstacle_grid
    e_idx = np.arange(num_envs)[:, None]
    for t in range(c.episode_length):
        prev = env.state
        actions = _policy(policy, rng, num_envs, U, t, held)
        obs, r, term, trunc, info = env.step(actions)
        s = env.state
        xy = s.uav_xy
        # Inside the map, not in an obstacle.
        assert np.all((xy >= 0) & (xy < L))
        cells = np.floor(xy).astype(np.int64)
        assert not grid[e_idx, cells[..., 0], cells[..., 1]].any()
        # Collided UAVs stay put with zero velocity.
        col = info["collision"]
        np.testing.assert_array_equal(xy[col], prev.uav_xy[col])
        assert np.all(s.uav_v[col] == 0.0)
        assert np.all(np.linalg.norm(s.uav_v, axis=-1) <= c.speed_limit + 1e-9)
        # Battery.
        assert np.all((s.battery >= 0) & (s.battery <= 1))
        np.testing.assert_array_equal(info["battery"], s.battery)
        # Adjacency.
        A = info["adjacency"]
        np.testing.assert_array_equal(A, A.transpose(0, 2, 1))
        assert A[:, np.arange(U), np.arange(U)].all()
        d = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
        assert not (A & (d > c.r_comm)).any()
        if dropout == 0.0:
            np.testing.assert_array_equal(A, d <= c.r_comm)
        if dropout == 1.0:
            assert A.sum() == num_envs * U
        assert np.isfinite(r).all() and not term.any()
        covered.append(info["covered"])
        energies.append(info["energy"])
        np.testing.assert_array_equal(r, env.last_terms.learning)   # task reward + shaping
        rewards.append(env.last_terms.total)                        # what the metrics count
        f = env.metrics()["fairness"]
        anything = np.sum(covered, axis=0).any(-1)
        assert np.all(f[~anything] == 0.0)
        assert np.all((f[anything] >= 1.0 / K - 1e-9) & (f[anything] <= 1.0 + 1e-9))

    assert trunc.all()
    fm = info["final_metrics"]
    T = c.episode_length
    w = np.sum(covered, axis=0)
    wd = w * env.world.poi_data
    cov_idx = wd.sum(-1) / (K * T)
    den = K * (wd ** 2).sum(-1)
    fair = np.where(den > 0, wd.sum(-1) ** 2 / np.where(den > 0, den, 1), 0.0)
    energy = np.sum(energies, axis=0).sum(-1) / (T * U)
    ref = {"coverage": cov_idx, "fairness": fair, "energy": energy,
           "cfe": cov_idx * fair / energy, "reward": np.sum(rewards, axis=0).sum(-1)}
    for k in METRIC_NAMES:
        np.testing.assert_allclose(fm[k], ref[k], rtol=1e-9, atol=1e-12)


@settings(max_examples=8, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), steps=st.integers(1, 12))
def test_observations_match_reference_along_a_rollout(helpers, seed, steps):
    cfg = helpers.config("tiny")
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=seed)
    c = cfg.env
    env.reset()
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs, *_ = env.step(rng.integers(0, 17, (2, c.num_uavs)))
    w, s = env.world, env.state
    for e in range(2):
        ref = helpers.ref_local(c.map_size, c.r_obs, w.poi_xy[e], w.poi_data[e], w.obstacle_grid[e],
                        s.uav_xy[e])
        np.testing.assert_allclose(obs["local"][e], ref, rtol=1e-5, atol=1e-5)
        ref = helpers.ref_satellite(c.map_size, c.satellite_size, w.poi_xy[e], w.poi_data[e],
                            w.obstacle_grid[e], s.sat_cell[e])
        np.testing.assert_allclose(obs["satellite"][e], ref, rtol=1e-5, atol=1e-5)
