"""Observation channels (DESIGN §1.5) against the brute-force reference rasteriser of
tests/conftest.py (plain Python loops over cells).

Implementation choices checked here:
- the cell of a position is floor(x), floor(y) (clipped to the map);
- local window entry [a, b] is the cell (cx − R + a, cy − R + b), R = R_obs, S = 2R + 1; entries with
  (a − R)² + (b − R)² > R² are 0 in every channel; inside the disc, off-map cells are obstacles
  (channel 1 = 1) with no PoIs or UAVs; channel 2 is 1 (not a count) where another UAV's cell is;
- satellite block of cell i is i·Ls // L (blocks may be uneven); channel 1 is the obstacle fraction
  of the block's cells; channel 2 counts UAVs per block at the snapshot (``State.sat_cell``);
- global_view puts −1 in channel 2 at the agent's own snapshot block and is the shared map
  elsewhere;
- self = (x/L, y/L, v_x/v_max, v_y/v_max, φ, then (station − uav)/L for every station in order).
"""

from __future__ import annotations

import numpy as np
import pytest

from sagmcs.env.observe import (global_view, local_view, observe, satellite_cells, satellite_map,
                                self_view)


# --------------------------------------------------------------------------- scenes

def _random_scene(helpers, preset, seed, E=2, density=0.25, **overrides):
    cfg = helpers.config(preset, comm_dropout=0.0, **overrides)
    env_cfg = cfg.env
    L, C = env_cfg.map_size, env_cfg.num_stations
    U = env_cfg.num_uavs
    rng = np.random.default_rng(seed)
    grid = rng.random((E, L, L)) < density
    K = 30
    poi_xy = rng.uniform(0, L, (E, K, 2))
    poi_xy[:, :5] = poi_xy[:, :1]                      # several PoIs in one cell
    poi_xy[:, 5] = [0.0, 0.0]
    poi_xy[:, 6] = [np.nextafter(L, 0), np.nextafter(L, 0)]
    poi_data = rng.uniform(0.5, 5.0, (E, K))
    station_xy = rng.uniform(0, L, (E, C, 2))
    world = helpers.build_world(env_cfg, poi_xy, poi_data, station_xy, grid)
    uav_xy = rng.uniform(0, L, (E, U, 2))
    # Edges and corners exercise the off-map part of the window; two UAVs share a cell.
    uav_xy[0, 0] = [0.3, 0.7]
    uav_xy[0, 1] = [L - 0.2, 1.5]
    uav_xy[-1, 0] = [L - 0.01, L - 0.01]
    uav_xy[-1, 1] = [L / 2 + 0.1, 2.9]
    if U > 2:
        uav_xy[0, 2] = uav_xy[0, 0] + [0.5, 0.1]      # same cell as UAV 0
    if U > 3:
        uav_xy[0, 3] = uav_xy[0, 0] + [2.0, 1.0]      # close by, inside UAV 0's window
    return cfg, world, uav_xy, rng


@pytest.mark.parametrize("preset,overrides", [
    ("tiny", {}), ("small", {}), ("paper", {"num_uavs": 6}),
    ("tiny", {"observation_radius": 30.0}),
    ("tiny", {"observation_radius": 10.0, "coverage_radius": 10.0}),
])
@pytest.mark.parametrize("seed", [0, 1])
def test_local_view_matches_reference(helpers, preset, overrides, seed):
    cfg, world, uav_xy, _ = _random_scene(helpers, preset, seed, **overrides)
    env_cfg = cfg.env
    out = local_view(env_cfg, world, uav_xy)
    S, R = env_cfg.window, env_cfg.r_obs
    assert out.shape == (uav_xy.shape[0], env_cfg.num_uavs, 3, S, S)
    assert out.dtype == np.float32
    for e in range(uav_xy.shape[0]):
        ref = helpers.ref_local(env_cfg.map_size, R, world.poi_xy[e], world.poi_data[e],
                        world.obstacle_grid[e], uav_xy[e])
        np.testing.assert_allclose(out[e], ref, rtol=1e-5, atol=1e-5)


def test_local_view_hand_scene(helpers):
    """One obstacle cell, one PoI, UAV in the map corner: check the exact window entries."""
    cfg = helpers.scene_config("tiny")              # L = 60, R_obs = 4, S = 9
    env_cfg = cfg.env
    grid = helpers.empty_grid(env_cfg)
    grid[2, 1] = True
    pois = np.array([[1.5, 3.2], [1.9, 3.9], [58.0, 58.0]])
    world = helpers.build_world(env_cfg, pois, [2.0, 0.5, 1.0], np.ones((3, 2)), grid)
    uav_xy = np.array([[[0.5, 0.5], [3.5, 0.2], [30.0, 30.0], [59.5, 59.5]]])
    out = local_view(env_cfg, world, uav_xy)[0, 0]   # UAV 0 at cell (0, 0): window centre (4, 4)
    R = 4
    # obstacle (2, 1) → entry (2 + R, 1 + R)
    assert out[1, 6, 5] == 1.0
    # PoIs in cell (1, 3) → entry (5, 7), summed
    assert out[0, 5, 7] == pytest.approx(2.5)
    # UAV 1 in cell (3, 0) → entry (7, 4)
    assert out[2, 7, 4] == 1.0 and out[2].sum() == 1.0
    # off-map inside the disc: cell (−1, 0) → entry (3, 4); disc corner (0, 0) is masked to 0
    assert out[1, 3, 4] == 1.0
    assert out[:, 0, 0].sum() == 0.0
    # own cell holds no "other UAV"
    assert out[2, R, R] == 0.0
    # number of off-map obstacle entries: disc cells with i < 0 or j < 0
    disc = [(a, b) for a in range(9) for b in range(9) if (a - R) ** 2 + (b - R) ** 2 <= R * R]
    off = [(a, b) for a, b in disc if a - R < 0 or b - R < 0]
    assert out[1].sum() == len(off) + 1
    # UAV 3 in the far corner sees PoI 2 in cell (58, 58) → entry (3, 3)
    out3 = local_view(env_cfg, world, uav_xy)[0, 3]
    assert out3[0, 3, 3] == pytest.approx(1.0)


@pytest.mark.parametrize("preset,overrides", [
    ("tiny", {}),                                   # L = 60, Ls = 12 (even blocks of 5)
    ("small", {"satellite_size": 40}),              # L = 100, Ls = 40 (blocks of 3 and 2)
    ("tiny", {"satellite_size": 7}),                # L = 60, Ls = 7 (blocks of 8 and 9)
    ("tiny", {"satellite_size": 60}),               # one cell per block
    ("tiny", {"satellite_size": 1}),                # one block
    ("small", {}),                                  # L = 100, Ls = 20
    ("paper", {"num_uavs": 6}),                     # L = 200, Ls = 40
])
def test_satellite_map_matches_reference(helpers, preset, overrides):
    cfg, world, uav_xy, _ = _random_scene(helpers, preset, 3, **overrides)
    env_cfg = cfg.env
    L, Ls = env_cfg.map_size, env_cfg.satellite_size
    sat_cell = satellite_cells(env_cfg, uav_xy)
    for e in range(uav_xy.shape[0]):
        assert [tuple(c) for c in sat_cell[e]] == helpers.ref_block(L, Ls, uav_xy[e])
    out = satellite_map(env_cfg, world, sat_cell)
    assert out.shape == (uav_xy.shape[0], 3, Ls, Ls) and out.dtype == np.float32
    for e in range(uav_xy.shape[0]):
        ref = helpers.ref_satellite(L, Ls, world.poi_xy[e], world.poi_data[e], world.obstacle_grid[e],
                            sat_cell[e])
        np.testing.assert_allclose(out[e], ref, rtol=1e-5, atol=1e-5)


def test_satellite_counts_use_snapshot_cells_not_positions(helpers):
    cfg, world, uav_xy, _ = _random_scene(helpers, "tiny", 4, E=1)
    env_cfg = cfg.env
    stale = np.array([[[0, 0], [0, 0], [11, 11], [5, 6]]])
    out = satellite_map(env_cfg, world, stale)
    assert out[0, 2, 0, 0] == 2 and out[0, 2, 11, 11] == 1 and out[0, 2, 5, 6] == 1
    assert out[0, 2].sum() == 4


def test_global_view_marks_own_block(helpers):
    cfg, world, uav_xy, _ = _random_scene(helpers, "tiny", 5, E=2)
    env_cfg = cfg.env
    state = helpers.make_state(env_cfg, uav_xy)
    obs = observe(env_cfg, world, state)
    view = global_view(obs)
    E, U, Ls = 2, env_cfg.num_uavs, env_cfg.satellite_size
    assert view.shape == (E, U, 3, Ls, Ls)
    for e in range(E):
        for u in range(U):
            ref = obs["satellite"][e].astype(np.float64).copy()
            p, q = state.sat_cell[e, u]
            ref[2, p, q] = -1.0
            np.testing.assert_array_equal(view[e, u], ref)
    # Two UAVs in one block: both see −1 there, the shared map holds 2.
    p, q = state.sat_cell[0, 0]
    assert tuple(state.sat_cell[0, 2]) == (p, q)
    assert obs["satellite"][0, 2, p, q] >= 2
    assert view[0, 0, 2, p, q] == -1 and view[0, 2, 2, p, q] == -1
    # global_view does not modify the observation it expands.
    assert (obs["satellite"] >= 0).all()


def test_self_view(helpers):
    cfg = helpers.config("tiny")
    env_cfg = cfg.env
    L, vmax = env_cfg.map_size, env_cfg.speed_limit
    stations = np.array([[30.0, 30.0], [50.0, 10.0], [5.0, 55.0]])
    world = helpers.build_world(env_cfg, np.array([[1.0, 1.0]]), [3.0], stations,
                                helpers.empty_grid(env_cfg))
    uav_xy = np.array([[12.0, 18.0], [0.5, 59.0], [30.0, 30.0], [45.25, 7.5]])
    uav_v = np.array([[1.2, 0.0], [-0.3, 0.6], [0.0, 0.0], [0.5, -0.5]])
    battery = np.array([1.0, 0.25, 0.0, 0.6])
    state = helpers.make_state(env_cfg, uav_xy, uav_v, battery)
    out = self_view(env_cfg, world, state)
    assert out.shape == (1, 4, env_cfg.self_dim) and out.dtype == np.float32
    for u in range(4):
        ref = [uav_xy[u, 0] / L, uav_xy[u, 1] / L, uav_v[u, 0] / vmax, uav_v[u, 1] / vmax,
               battery[u]]
        for c in range(3):
            ref += [(stations[c, 0] - uav_xy[u, 0]) / L, (stations[c, 1] - uav_xy[u, 1]) / L]
        np.testing.assert_allclose(out[0, u], ref, rtol=1e-6, atol=1e-7)


def test_observe_bundles_channels_and_is_pure(helpers):
    cfg, world, uav_xy, _ = _random_scene(helpers, "tiny", 6, E=2)
    env_cfg = cfg.env
    state = helpers.make_state(env_cfg, uav_xy, battery=np.full((2, 4), 0.5))
    obs = observe(env_cfg, world, state)
    assert set(obs) == {"local", "satellite", "satellite_cell", "self"}
    np.testing.assert_array_equal(obs["local"], local_view(env_cfg, world, uav_xy))
    np.testing.assert_array_equal(obs["satellite"], satellite_map(env_cfg, world, state.sat_cell))
    np.testing.assert_array_equal(obs["satellite_cell"], state.sat_cell)
    np.testing.assert_array_equal(obs["self"], self_view(env_cfg, world, state))
    obs["satellite_cell"][...] = 0                 # a copy, not the state's array
    assert state.sat_cell.any()
    again = observe(env_cfg, world, state)
    for k in ("local", "satellite", "self"):
        np.testing.assert_array_equal(again[k], obs[k])
