"""The batched SagMcsEnv (DESIGN §1.8): seeding, input validation, truncation, satellite refresh,
dropout extremes and a step recomputed from the pure functions.

Implementation choices checked here:
- ``reset(seed)`` re-seeds every env (reproducible); ``reset()`` continues the generators;
- a rejected ``step`` raises ValueError before touching anything: state, counters and the
  dropout generators are unchanged (a twin env that never saw the bad call stays identical);
- all envs truncate together at T, ``terminated`` is always False, ``final_metrics`` appears only
  in the info of the last step; stepping after that raises until ``reset``;
- the satellite snapshot (``State.sat_cell``) refreshes when the new t is a multiple of n;
- coverage, adjacency and charging use end-of-step positions.
"""

from __future__ import annotations

import numpy as np
import pytest

from sagmcs.env import SagMcsEnv, make_env, physics
from sagmcs.env.observe import global_view, observe, satellite_cells
from sagmcs.env.reward import (coverage, nearest_station, reward, shaping_enabled,
                               shaping_potential)


def _env(helpers, preset="tiny", num_envs=2, seed=0, **overrides):
    cfg = helpers.config(preset, **overrides)
    return SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=seed)


def _actions(env, rng):
    return rng.integers(0, 17, (env.num_envs, env.num_agents))


def _rollout(env, seed, steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, None, info)]
    for _ in range(steps):
        obs, r, _, _, info = env.step(_actions(env, rng))
        out.append((obs, r, info))
    return out


def _assert_same(a, b):
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b):
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        if ra is not None:
            np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(ia["adjacency"], ib["adjacency"])


# --------------------------------------------------------------------------- reset and shapes

def test_reset_shapes_and_info(helpers):
    env = _env(helpers, "tiny", num_envs=3)
    cfg = env.cfg
    obs, info = env.reset()
    E, U, S, Ls = 3, cfg.num_uavs, cfg.window, cfg.satellite_size
    assert obs["local"].shape == (E, U, 3, S, S) and obs["local"].dtype == np.float32
    assert obs["satellite"].shape == (E, 3, Ls, Ls)
    assert obs["satellite_cell"].shape == (E, U, 2)
    assert obs["self"].shape == (E, U, cfg.self_dim)
    assert global_view(obs).shape == (E, U, 3, Ls, Ls)
    for k in ("adjacency", "covered", "energy", "battery", "collision", "charging"):
        assert k in info
    assert info["adjacency"].shape == (E, U, U) and info["covered"].shape == (E, cfg.num_pois)
    np.testing.assert_array_equal(env.state.battery, 1.0)
    np.testing.assert_array_equal(env.state.uav_v, 0.0)
    assert env.state.t == 0
    np.testing.assert_array_equal(env.state.sat_cell, satellite_cells(cfg, env.state.uav_xy))


def test_before_reset_everything_raises(helpers):
    env = _env(helpers)
    with pytest.raises(ValueError):
        env.step(np.zeros((2, 4), dtype=np.int64))
    with pytest.raises(ValueError):
        _ = env.state
    with pytest.raises(ValueError):
        _ = env.world


@pytest.mark.parametrize("bad", [-1, 1.5, "x"])
def test_bad_seed_or_num_envs(helpers, bad):
    cfg = helpers.config("tiny")
    with pytest.raises(ValueError):
        SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=bad)
    if bad != "x":
        with pytest.raises(ValueError):
            SagMcsEnv(cfg.env, cfg.reward, num_envs=bad)


# --------------------------------------------------------------------------- seeding

def test_same_seed_same_trajectory(helpers):
    a = _rollout(_env(helpers, seed=1), seed=123, steps=12)
    b = _rollout(_env(helpers, seed=999), seed=123, steps=12)
    _assert_same(a, b)


def test_constructor_seed_reproducible(helpers):
    e1, e2 = _env(helpers, seed=7), _env(helpers, seed=7)
    e1.reset(), e2.reset()
    np.testing.assert_array_equal(e1.world.poi_xy, e2.world.poi_xy)
    np.testing.assert_array_equal(e1.state.uav_xy, e2.state.uav_xy)


def test_reset_seed_reproduces_after_stepping(helpers):
    env = _env(helpers, "small", num_envs=2)
    first = _rollout(env, seed=5, steps=8)
    _rollout(env, seed=None, steps=3)                # continue with other worlds in between
    again = _rollout(env, seed=5, steps=8)
    _assert_same(first, again)


def test_different_seeds_differ(helpers):
    a = _rollout(_env(helpers), seed=1, steps=3)
    b = _rollout(_env(helpers), seed=2, steps=3)
    assert not np.array_equal(a[0][0]["self"], b[0][0]["self"])
    assert not np.array_equal(a[-1][1], b[-1][1])


def test_reset_without_seed_gives_a_new_world(helpers):
    env = _env(helpers, seed=3)
    env.reset()
    poi = env.world.poi_xy.copy()
    env.reset()
    assert not np.array_equal(poi, env.world.poi_xy)


def test_envs_in_one_batch_differ(helpers):
    env = _env(helpers, num_envs=3, seed=0)
    env.reset()
    assert not np.array_equal(env.world.poi_xy[0], env.world.poi_xy[1])
    assert not np.array_equal(env.state.uav_xy[1], env.state.uav_xy[2])


# --------------------------------------------------------------------------- bad input

def _snapshot(env):
    s = env.state
    return (s.uav_xy.copy(), s.uav_v.copy(), s.battery.copy(), s.sat_cell.copy(), s.t,
            env._tracker.t, env._tracker.w.copy())


def _assert_unchanged(env, snap, state_obj):
    assert env.state is state_obj
    now = _snapshot(env)
    for x, y in zip(snap, now):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("bad", [
    np.zeros((2, 3), dtype=np.int64),                # wrong shape
    np.zeros((4,), dtype=np.int64),
    np.zeros((2, 4, 1), dtype=np.int64),
    np.zeros((2, 4), dtype=np.float64),              # float dtype
    np.zeros((2, 4), dtype=np.float32),
    np.zeros((2, 4), dtype=bool),                    # bool dtype
    np.full((2, 4), 17, dtype=np.int64),             # out of range
    np.array([[0, 0, 0, -1], [0, 0, 0, 0]]),
    np.array([[0, 0, 0, 99], [0, 0, 0, 0]], dtype=np.int8),
    [[0.0, 1.0, 2.0, 3.0], [0.0, 1.0, 2.0, 3.0]],   # python floats
    [[True, False, True, False], [True] * 4],
    [["a", "b", "c", "d"]] * 2,
], ids=lambda a: f"{np.asarray(a).dtype}{np.asarray(a).shape}")
def test_bad_actions_raise_and_leave_state_unchanged(helpers, bad):
    env, twin = _env(helpers, seed=4), _env(helpers, seed=4)
    env.reset(), twin.reset()
    rng = np.random.default_rng(0)
    acts = _actions(env, rng)
    env.step(acts), twin.step(acts)
    state_obj, snap = env.state, _snapshot(env)
    with pytest.raises(ValueError):
        env.step(bad)
    _assert_unchanged(env, snap, state_obj)
    # The rejected call consumed no randomness: both envs continue identically.
    acts = _actions(env, rng)
    o1, r1, _, _, i1 = env.step(acts)
    o2, r2, _, _, i2 = twin.step(acts)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(i1["adjacency"], i2["adjacency"])
    np.testing.assert_array_equal(o1["local"], o2["local"])


@pytest.mark.parametrize("dtype", [np.int8, np.uint8, np.int16, np.int32, np.uint32, np.uint64,
                                   "list"])
def test_good_action_dtypes_accepted(helpers, dtype):
    """Any integer dtype (or a nested list) steps exactly as the same int64 actions do: same
    observations, rewards, flags, adjacency and state."""
    env, twin = _env(helpers, seed=0), _env(helpers, seed=0)
    env.reset(seed=3), twin.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(3):
        acts = _actions(env, rng)
        acts[0, :2] = (0, physics.NUM_ACTIONS - 1)         # both ends of the action range
        given = acts.tolist() if dtype == "list" else acts.astype(dtype)
        assert np.array_equal(np.asarray(given), acts)     # the conversion lost nothing
        o1, r1, term1, trunc1, i1 = env.step(given)
        o2, r2, term2, trunc2, i2 = twin.step(acts.astype(np.int64))
        for k in o2:
            np.testing.assert_array_equal(o1[k], o2[k], err_msg=k)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(term1, term2)
        np.testing.assert_array_equal(trunc1, trunc2)
        np.testing.assert_array_equal(i1["adjacency"], i2["adjacency"])
        for x, y in zip(_snapshot(env), _snapshot(twin)):
            np.testing.assert_array_equal(x, y)
    start = _env(helpers, seed=0)
    start.reset(seed=3)
    assert env.state.t == 3 and not np.array_equal(env.state.uav_xy, start.state.uav_xy)  # moved


def test_step_after_truncation_raises_until_reset(helpers):
    env = _env(helpers, seed=0)
    env.reset()
    T = env.cfg.episode_length
    zeros = np.zeros((2, 4), dtype=np.int64)
    for t in range(1, T + 1):
        _, _, term, trunc, info = env.step(zeros)
        assert not term.any()
        assert trunc.shape == (2,) and trunc.all() == (t == T) and trunc.any() == (t == T)
        assert ("final_metrics" in info) == (t == T)
    state_obj, snap = env.state, _snapshot(env)
    with pytest.raises(ValueError):
        env.step(zeros)
    _assert_unchanged(env, snap, state_obj)
    env.reset()
    env.step(zeros)
    assert env.state.t == 1


def test_state_arrays_are_read_only(helpers):
    env = _env(helpers, seed=0)
    env.reset()
    env.step(np.zeros((2, 4), dtype=np.int64))
    for name in ("uav_xy", "uav_v", "battery", "sat_cell"):
        with pytest.raises(ValueError):
            getattr(env.state, name)[0, 0] = 0


# --------------------------------------------------------------------------- comm dropout

@pytest.mark.parametrize("preset", ["tiny", "small"])
def test_comm_dropout_extremes(helpers, preset):
    for p in (0.0, 1.0):
        env = _env(helpers, preset, num_envs=3, seed=2, comm_dropout=p)
        _, info = env.reset()
        rng = np.random.default_rng(1)
        infos = [info]
        for _ in range(10):
            infos.append(env.step(_actions(env, rng))[4])
        A = infos[-1]["adjacency"]
        xy = env.state.uav_xy
        d = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
        if p == 0.0:
            np.testing.assert_array_equal(A, d <= env.cfg.r_comm)
        else:
            np.testing.assert_array_equal(A, np.broadcast_to(np.eye(env.num_agents, dtype=bool),
                                                             A.shape))


def test_env_trajectory_does_not_depend_on_the_batch_under_dropout(helpers):
    """Env i of a batch of 4 and env i of a batch of 2, same seed and the same actions for it,
    at comm dropout 0.5: the same world, observations, links, rewards and metrics, step by step
    (its links are drawn from its own generator, not from one shared by the batch)."""
    big = _env(helpers, num_envs=4, comm_dropout=0.5)
    small = _env(helpers, num_envs=2, comm_dropout=0.5)
    ob, ib = big.reset(seed=9)
    os_, is_ = small.reset(seed=9)
    rng = np.random.default_rng(0)
    dropped = 0
    for step in range(12):
        for k in ob:
            np.testing.assert_array_equal(ob[k][:2], os_[k][:2], err_msg=f"{k} at step {step}")
        np.testing.assert_array_equal(ib["adjacency"][:2], is_["adjacency"][:2])
        acts = _actions(big, rng)
        ob, rb, _, _, ib = big.step(acts)
        os_, rs, _, _, is_ = small.step(acts[:2])
        np.testing.assert_array_equal(rb[:2], rs)
        dropped += int((~ib["adjacency"][:2]).sum())
    assert dropped > 0                                  # not every pair was linked


def test_comm_dropout_zero_links_everyone_in_range(helpers):
    """A hand-made state with all UAVs inside R_comm of each other and no dropout: complete graph."""
    cfg = helpers.scene_config("tiny", comm_dropout=0.0)
    env_cfg = cfg.env
    world = helpers.build_world(env_cfg, np.array([[1.0, 1.0]]), [3.0],
                                np.array([[50.0, 50.0]] * 3), helpers.empty_grid(env_cfg))
    xy = [[20.0, 20.0], [22.0, 20.0], [20.0, 22.0], [21.0, 21.0]]
    env = helpers.forced_env(cfg, world, helpers.make_state(env_cfg, xy))
    A = env.step(np.zeros((1, 4), dtype=np.int64))[4]["adjacency"]
    np.testing.assert_array_equal(A, True)
    env = helpers.forced_env(helpers.scene_config("tiny", comm_dropout=1.0), world,
                             helpers.make_state(env_cfg, xy))
    A = env.step(np.zeros((1, 4), dtype=np.int64))[4]["adjacency"]
    np.testing.assert_array_equal(A[0], np.eye(4, dtype=bool))


def test_comm_dropout_half_drops_about_half(helpers):
    cfg = helpers.scene_config("tiny", comm_dropout=0.5)
    env_cfg = cfg.env
    world = helpers.build_world(env_cfg, np.array([[1.0, 1.0]]), [3.0],
                                np.array([[50.0, 50.0]] * 3), helpers.empty_grid(env_cfg))
    xy = [[20.0, 20.0], [22.0, 20.0], [20.0, 22.0], [21.0, 21.0]]
    env = helpers.forced_env(cfg, world, helpers.make_state(env_cfg, xy))
    kept = []
    for _ in range(env_cfg.episode_length):
        A = env.step(np.zeros((1, 4), dtype=np.int64))[4]["adjacency"][0]
        np.testing.assert_array_equal(A, A.T)
        kept.append(A[np.triu_indices(4, 1)])
    frac = np.mean(kept)                             # 6 links × 40 steps = 240 draws
    assert 0.35 < frac < 0.65


# --------------------------------------------------------------------------- satellite refresh

def test_satellite_snapshot_refreshes_every_n_steps(helpers):
    env = _env(helpers, seed=8)
    obs, _ = env.reset()
    n = env.cfg.satellite_period
    snap = env.state.sat_cell.copy()
    for t in range(1, 3 * n + 1):
        obs, *_ = env.step(np.full((2, 4), 9 + (t // 4) % 8))
        current = satellite_cells(env.cfg, env.state.uav_xy)
        if t % n == 0:
            snap = current
        np.testing.assert_array_equal(env.state.sat_cell, snap)
        np.testing.assert_array_equal(obs["satellite_cell"], snap)
        counts = obs["satellite"][:, 2]
        for e in range(2):
            ref = np.zeros_like(counts[e])
            for p, q in snap[e]:
                ref[p, q] += 1
            np.testing.assert_array_equal(counts[e], ref)


# --------------------------------------------------------------------------- a step recomputed

@pytest.mark.parametrize("preset", ["tiny", "small", "paper"])
def test_step_recomputed_from_pure_functions(helpers, preset):
    """With comm_dropout = 0 a step is a deterministic function of (world, state, actions)."""
    num_envs = 1 if preset == "paper" else 2
    env = _env(helpers, preset, num_envs=num_envs, seed=11, comm_dropout=0.0)
    cfg, rcfg = env.cfg, env.reward_cfg
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(6):
        env.step(_actions(env, rng))
    world, s = env.world, env.state
    a = _actions(env, rng)
    obs, r, _, _, info = env.step(a)

    xy, v, col = physics.move(cfg, world.obstacle_grid, s.uav_xy, s.uav_v, a)
    e = physics.step_energy(cfg.energy, np.linalg.norm(v, axis=-1) * cfg.meters_per_cell)
    active = s.battery > 0
    eps = np.maximum(s.battery - e / cfg.battery_capacity, 0)
    dist = nearest_station(xy, world.station_xy)
    charging = dist <= cfg.r_charge
    E, U = s.battery.shape
    links = physics.adjacency(xy, cfg.r_comm, np.ones((E, U, U), bool))
    cov = coverage(xy, active, world.poi_xy, cfg.r_cov)
    terms = reward(rcfg, cov, world.poi_data, links, dist, cfg.map_size, charging, e, eps, active,
                   col)
    np.testing.assert_allclose(env.state.uav_xy, xy)
    np.testing.assert_allclose(env.state.uav_v, v)
    np.testing.assert_array_equal(info["collision"], col)
    np.testing.assert_allclose(info["energy"], e)
    np.testing.assert_array_equal(info["charging"], charging)
    np.testing.assert_allclose(info["battery"], np.where(charging, 1.0, eps))
    np.testing.assert_array_equal(info["adjacency"], links)
    np.testing.assert_array_equal(info["covered"], cov.any(1))
    learning = terms.total
    if shaping_enabled(rcfg):   # potential-based shaping of the learner's reward (small preset)
        phi = shaping_potential(rcfg, s.battery, nearest_station(s.uav_xy, world.station_xy),
                                cfg.map_size)
        phi_next = shaping_potential(rcfg, np.where(charging, 1.0, eps), dist, cfg.map_size)
        learning = terms.total + rcfg.shaping_discount * phi_next - phi
        assert not np.allclose(learning, terms.total)
    np.testing.assert_allclose(r, learning)
    np.testing.assert_allclose(env.last_terms.total, terms.total)
    again = observe(cfg, world, env.state)
    for k in again:
        np.testing.assert_array_equal(obs[k], again[k])


def test_make_env_presets(helpers):
    for preset in ("tiny", "small", "paper"):
        env = make_env(preset, num_envs=1, seed=0)
        obs, _ = env.reset()
        assert obs["local"].shape[-1] == env.cfg.window
