"""World generation (DESIGN §1.1): PoIs, data, stations, obstacles, start positions, rasters.

Implementation choices checked here:
- obstacles are rasterised by cell centre; "an obstacle covers a station / cluster centre" means
  it covers the cell floor(station) / floor(centre);
- PoIs are resampled until their cell floor(p) is free;
- d(k) ~ U[lo, hi] is rescaled by one common factor so that Σ d = 3K (so max/min <= hi/lo);
- start positions are a free cell in [ceil(0.1L), floor(0.9L)) plus a uniform offset, one UAV per
  cell;
- ``SagMcsEnv.reset(seed)`` gives env i the world of child i of ``SeedSequence(seed)``.
"""

from __future__ import annotations

import numpy as np
import pytest

from sagmcs.env import make_env, world as world_mod
from sagmcs.env.world import _local_rasters, _satellite_rasters, generate_worlds

CASES = [("tiny", s) for s in range(6)] + [("small", s) for s in range(4)] + [("paper", 0),
                                                                            ("paper", 1)]


def _generate(helpers, preset, seed, E=2, monkeypatch=None, **overrides):
    cfg = helpers.config(preset, **overrides).env
    centres = []
    if monkeypatch is not None:
        original = world_mod._cluster_centres

        def spy(c, rng):
            out = original(c, rng)
            centres.append(out.copy())
            return out

        monkeypatch.setattr(world_mod, "_cluster_centres", spy)
    rngs = [np.random.default_rng([seed, i]) for i in range(E)]
    world, start = generate_worlds(cfg, rngs)
    return cfg, world, start, centres


@pytest.mark.parametrize("preset,seed", CASES)
def test_world_invariants(helpers, monkeypatch, preset, seed):
    cfg, world, start, centres = _generate(helpers, preset, seed, monkeypatch=monkeypatch)
    L, K, C, U = cfg.map_size, cfg.num_pois, cfg.num_stations, cfg.num_uavs
    E = 2
    assert world.poi_xy.shape == (E, K, 2) and world.poi_data.shape == (E, K)
    assert world.station_xy.shape == (E, C, 2) and world.obstacle_grid.shape == (E, L, L)
    assert world.obstacle_grid.dtype == bool and start.shape == (E, U, 2)
    assert len(centres) == E
    for e in range(E):
        grid = world.obstacle_grid[e]
        assert grid.any()                                        # obstacles were placed
        # PoIs inside the map and not in obstacles.
        p = world.poi_xy[e]
        assert np.all((p >= 0) & (p < L))
        pc = np.floor(p).astype(int)
        assert not grid[pc[:, 0], pc[:, 1]].any()
        # Data: Σ d = 3K, every d(k) in a common rescaling of [1, 5].
        d = world.poi_data[e]
        assert d.sum() == pytest.approx(3.0 * K, rel=1e-12)
        lo, hi = cfg.poi_data_range
        assert d.min() > 0 and d.max() / d.min() <= hi / lo + 1e-9
        # Stations inside the map, their cells free; cluster centres' cells free.
        s = world.station_xy[e]
        assert np.all((s >= 0) & (s < L))
        sc = np.floor(s).astype(int)
        assert not grid[sc[:, 0], sc[:, 1]].any()
        cen = centres[e]
        assert cen.shape == (cfg.num_clusters, 2)
        cc = np.floor(cen).astype(int)
        assert not grid[cc[:, 0], cc[:, 1]].any()
        # Cluster centres in [0.15L, 0.85L]², pairwise >= 0.25L.
        assert np.all((cen >= 0.15 * L) & (cen <= 0.85 * L))
        gaps = np.linalg.norm(cen[:, None] - cen[None], axis=-1)[np.triu_indices(len(cen), 1)]
        assert gaps.min() >= cfg.cluster_min_separation * L
        # Station c near its cluster centre c mod num_clusters (σ = 0.05L; 5σ is generous).
        for c in range(C):
            assert np.linalg.norm(s[c] - cen[c % len(cen)]) <= 5 * cfg.station_sigma * L * np.sqrt(2)
        # Start positions: free cells, inside [0.1L, 0.9L]², distinct cells.
        x = start[e]
        assert np.all((x >= 0.1 * L) & (x <= 0.9 * L))
        xc = np.floor(x).astype(int)
        assert not grid[xc[:, 0], xc[:, 1]].any()
        assert len({tuple(c) for c in xc}) == U


@pytest.mark.parametrize("preset", ["tiny", "small", "paper"])
def test_pois_cluster_around_their_centres(helpers, monkeypatch, preset):
    """PoI k belongs to cluster k mod 3 (K/3 each); the cluster's mean lies near its centre."""
    cfg, world, _, centres = _generate(helpers, preset, 11, E=1, monkeypatch=monkeypatch)
    L, K = cfg.map_size, cfg.num_pois
    owner = np.arange(K) % cfg.num_clusters
    for c in range(cfg.num_clusters):
        pts = world.poi_xy[0][owner == c]
        assert len(pts) == K // cfg.num_clusters
        # σ = 0.1L per axis; the mean of n points is within 5σ/√n (+ clipping slack).
        tol = 5 * cfg.cluster_sigma * L / np.sqrt(len(pts)) + 0.02 * L
        assert np.linalg.norm(pts.mean(0) - centres[0][c]) <= tol * np.sqrt(2)


def test_no_obstacles_when_counts_are_zero(helpers):
    cfg, world, start, _ = _generate(helpers, "tiny", 0, num_disc_obstacles=0,
                                     num_rect_obstacles=0)
    assert not world.obstacle_grid.any()
    np.testing.assert_array_equal(world.satellite_static[:, 1], 0.0)


def _components(grid):
    """4-connected components of a bool grid (plain BFS)."""
    seen = np.zeros_like(grid)
    comps = []
    for i, j in zip(*np.nonzero(grid)):
        if seen[i, j]:
            continue
        stack, cells = [(i, j)], []
        seen[i, j] = True
        while stack:
            a, b = stack.pop()
            cells.append((a, b))
            for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                x, y = a + da, b + db
                if 0 <= x < grid.shape[0] and 0 <= y < grid.shape[1] and grid[x, y] and not seen[x, y]:
                    seen[x, y] = True
                    stack.append((x, y))
        comps.append(np.array(cells))
    return comps


@pytest.mark.parametrize("seed", range(5))
def test_single_disc_obstacle_size(helpers, seed):
    cfg, world, _, _ = _generate(helpers, "paper", seed, E=1, num_disc_obstacles=1,
                                 num_rect_obstacles=0)
    s, L = cfg.scale, cfg.map_size
    grid = world.obstacle_grid[0]
    cells = np.argwhere(grid)
    assert len(cells) > 0
    comps = _components(grid)
    assert len(comps) == 1
    extent = cells.max(0) - cells.min(0) + 1
    assert np.all(extent <= 2 * 5.0 * s + 1)
    assert len(cells) <= np.pi * (5.0 * s + 0.75) ** 2
    touches_edge = cells.min() == 0 or cells.max() == L - 1
    if not touches_edge:
        assert len(cells) >= np.pi * (2.5 * s - 0.75) ** 2


@pytest.mark.parametrize("seed", range(5))
def test_single_rectangle_obstacle_size(helpers, seed):
    cfg, world, _, _ = _generate(helpers, "paper", seed, E=1, num_disc_obstacles=0,
                                 num_rect_obstacles=1)
    s, L = cfg.scale, cfg.map_size
    cells = np.argwhere(world.obstacle_grid[0])
    assert len(cells) > 0
    lo, hi = cells.min(0), cells.max(0)
    assert len(cells) == np.prod(hi - lo + 1)       # a filled axis-aligned rectangle
    extent = hi - lo + 1
    assert np.all(extent <= 10.0 * s + 1)
    for axis in range(2):
        if lo[axis] > 0 and hi[axis] < L - 1:
            assert extent[axis] >= 5.0 * s - 1


def test_rasters_match_world_arrays(helpers):
    cfg, world, _, _ = _generate(helpers, "tiny", 7)
    np.testing.assert_array_equal(world.local_static,
                                  _local_rasters(cfg, world.poi_xy, world.poi_data,
                                                 world.obstacle_grid))
    np.testing.assert_array_equal(world.satellite_static,
                                  _satellite_rasters(cfg, world.poi_xy, world.poi_data,
                                                     world.obstacle_grid))
    L, R = cfg.map_size, cfg.r_obs
    pad = world.local_static
    assert pad.shape == (2, 2, L + 2 * R, L + 2 * R)
    np.testing.assert_array_equal(pad[:, 1, R:R + L, R:R + L], world.obstacle_grid)
    border = np.ones_like(pad[:, 1], dtype=bool)
    border[:, R:R + L, R:R + L] = False
    assert (pad[:, 1][border] == 1.0).all() and (pad[:, 0][border] == 0.0).all()
    np.testing.assert_allclose(pad[:, 0].sum((1, 2)), world.poi_data.sum(1), rtol=1e-5)
    np.testing.assert_allclose(world.satellite_static[:, 0].sum((1, 2)), world.poi_data.sum(1),
                               rtol=1e-5)


def test_world_is_read_only(helpers):
    _, world, _, _ = _generate(helpers, "tiny", 0)
    for name in ("poi_xy", "poi_data", "station_xy", "obstacle_grid", "local_static",
                 "satellite_static"):
        with pytest.raises(ValueError):
            getattr(world, name)[(0,) * getattr(world, name).ndim] = 1


def test_generation_is_deterministic_per_generator(helpers):
    a = _generate(helpers, "small", 5)
    b = _generate(helpers, "small", 5)
    c = _generate(helpers, "small", 6)
    for name in ("poi_xy", "poi_data", "station_xy", "obstacle_grid"):
        np.testing.assert_array_equal(getattr(a[1], name), getattr(b[1], name))
    np.testing.assert_array_equal(a[2], b[2])
    assert not np.array_equal(a[1].poi_xy, c[1].poi_xy)
    # Envs of one batch get different worlds.
    assert not np.array_equal(a[1].poi_xy[0], a[1].poi_xy[1])


def test_reset_seed_gives_env_i_the_world_of_child_i(helpers):
    cfg = helpers.config("tiny")
    env = make_env(cfg, num_envs=3, seed=42)
    env.reset()
    children = np.random.SeedSequence(42).spawn(3)
    for i in range(3):
        w, start = generate_worlds(cfg.env, [np.random.Generator(np.random.PCG64(children[i]))])
        np.testing.assert_array_equal(env.world.poi_xy[i], w.poi_xy[0])
        np.testing.assert_array_equal(env.world.obstacle_grid[i], w.obstacle_grid[0])
        np.testing.assert_array_equal(env.state.uav_xy[i], start[0])
