"""Static world generation (DESIGN §1.1): PoI clusters, stations, obstacles and the rasters
that observations read. One :class:`World` holds E worlds stacked along the first axis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sagmcs.config import EnvConfig


@dataclass(frozen=True)
class World:
    """Everything that stays fixed within an episode, batched over E envs."""

    poi_xy: np.ndarray          # (E, K, 2) float64, continuous positions
    poi_data: np.ndarray        # (E, K) float64, d(k); each row sums to 3K
    station_xy: np.ndarray      # (E, C, 2) float64
    obstacle_grid: np.ndarray   # (E, L, L) bool, indexed [x cell, y cell]
    local_static: np.ndarray    # (E, 2, L+2R, L+2R) float32: PoI data per cell, obstacle (1 off-map)
    satellite_static: np.ndarray  # (E, 2, Ls, Ls) float32: PoI data per block, obstacle fraction

    def read_only(self) -> "World":
        for arr in vars(self).values():
            arr.flags.writeable = False
        return self


def cell_to_block(cells: np.ndarray, map_size: int, sat_size: int) -> np.ndarray:
    """Satellite block of integer cells: block = floor(cell·L_sat / L) (exact in integers)."""
    return (cells * sat_size) // map_size


def position_to_cell(xy: np.ndarray, map_size: int) -> np.ndarray:
    return np.clip(np.floor(xy).astype(np.int64), 0, map_size - 1)


def generate_worlds(cfg: EnvConfig, rngs: list[np.random.Generator]) -> tuple[World, np.ndarray]:
    """One world per generator, plus the UAV start positions (E, U, 2)."""
    parts = [_one_world(cfg, rng) for rng in rngs]
    stack = lambda i: np.stack([p[i] for p in parts])  # noqa: E731
    poi_xy, poi_data, station_xy, grid, start_xy = (stack(i) for i in range(5))
    world = World(poi_xy=poi_xy, poi_data=poi_data, station_xy=station_xy, obstacle_grid=grid,
                  local_static=_local_rasters(cfg, poi_xy, poi_data, grid),
                  satellite_static=_satellite_rasters(cfg, poi_xy, poi_data, grid))
    return world.read_only(), start_xy


def _one_world(cfg: EnvConfig, rng: np.random.Generator):
    L = cfg.map_size
    centres = _cluster_centres(cfg, rng)
    stations = np.empty((cfg.num_stations, 2))
    for c in range(cfg.num_stations):
        stations[c] = _clip(centres[c % len(centres)] + rng.normal(0, cfg.station_sigma * L, 2), L)
    protected = np.concatenate([stations, centres]).astype(np.int64)
    grid = _obstacles(cfg, rng, protected)
    poi_xy = _pois(cfg, rng, centres, grid)
    lo, hi = cfg.poi_data_range
    data = rng.uniform(lo, hi, cfg.num_pois)
    data *= 3.0 * cfg.num_pois / data.sum()
    start = _start_positions(cfg, rng, grid)
    return poi_xy, data, stations, grid, start


def _clip(xy: np.ndarray, L: int) -> np.ndarray:
    return np.clip(xy, 0.0, np.nextafter(float(L), 0.0))


def _cluster_centres(cfg: EnvConfig, rng: np.random.Generator) -> np.ndarray:
    L = cfg.map_size
    best, best_gap = None, -1.0
    for _ in range(1000):
        pts = rng.uniform(0.15 * L, 0.85 * L, (cfg.num_clusters, 2))
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
        gap = d.min()
        if gap >= cfg.cluster_min_separation * L:
            return pts
        if gap > best_gap:
            best, best_gap = pts, gap
    return best  # the most separated draw when the constraint cannot be met


def _obstacles(cfg: EnvConfig, rng: np.random.Generator, protected: np.ndarray) -> np.ndarray:
    """Discs and rectangles rasterised by cell centre; none may cover a protected cell."""
    L, s = cfg.map_size, cfg.scale
    grid = np.zeros((L, L), dtype=bool)
    shapes = ["disc"] * cfg.num_disc_obstacles + ["rect"] * cfg.num_rect_obstacles
    for shape in shapes:
        for _ in range(100):
            if shape == "disc":
                r = rng.uniform(*cfg.disc_radius_range) * s
                cx, cy = rng.uniform(0, L, 2)
                x0, x1 = int(max(np.floor(cx - r), 0)), int(min(np.ceil(cx + r), L))
                y0, y1 = int(max(np.floor(cy - r), 0)), int(min(np.ceil(cy + r), L))
                xs = np.arange(x0, x1)[:, None] + 0.5
                ys = np.arange(y0, y1)[None, :] + 0.5
                mask = (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r
            else:
                w, h = rng.uniform(*cfg.rect_side_range, 2) * s
                ax, ay = rng.uniform(0, L, 2)
                x0, x1 = int(max(np.ceil(ax - 0.5), 0)), int(min(np.floor(ax + w - 0.5) + 1, L))
                y0, y1 = int(max(np.ceil(ay - 0.5), 0)), int(min(np.floor(ay + h - 0.5) + 1, L))
                mask = np.ones((max(x1 - x0, 0), max(y1 - y0, 0)), dtype=bool)
            px, py = protected[:, 0], protected[:, 1]
            inside = (px >= x0) & (px < x1) & (py >= y0) & (py < y1)
            if inside.any() and mask[px[inside] - x0, py[inside] - y0].any():
                continue
            grid[x0:x1, y0:y1] |= mask
            break
    return grid


def _pois(cfg: EnvConfig, rng: np.random.Generator, centres: np.ndarray,
          grid: np.ndarray) -> np.ndarray:
    L = cfg.map_size
    owner = np.arange(cfg.num_pois) % len(centres)
    xy = np.empty((cfg.num_pois, 2))
    todo = np.ones(cfg.num_pois, dtype=bool)
    for _ in range(1000):
        n = int(todo.sum())
        if n == 0:
            break
        xy[todo] = _clip(centres[owner[todo]] + rng.normal(0, cfg.cluster_sigma * L, (n, 2)), L)
        cells = xy.astype(np.int64)
        todo = grid[cells[:, 0], cells[:, 1]]
    if todo.any():
        free = np.argwhere(~grid)
        xy[todo] = free[rng.choice(len(free), int(todo.sum()))] + rng.uniform(0, 1, (int(todo.sum()), 2))
    return xy


def _start_positions(cfg: EnvConfig, rng: np.random.Generator, grid: np.ndarray) -> np.ndarray:
    L = cfg.map_size
    lo, hi = int(np.ceil(0.1 * L)), int(np.floor(0.9 * L))
    sub = grid[lo:hi, lo:hi]
    free = np.argwhere(~sub) + lo
    if len(free) < cfg.num_uavs:
        raise ValueError(f"env.num_uavs: {cfg.num_uavs} UAVs but only {len(free)} free start cells")
    cells = free[rng.choice(len(free), cfg.num_uavs, replace=False)]
    return cells + rng.uniform(0.0, 1.0, (cfg.num_uavs, 2))


def _local_rasters(cfg: EnvConfig, poi_xy, poi_data, grid) -> np.ndarray:
    E, L, R = len(grid), cfg.map_size, cfg.r_obs
    pad = np.zeros((E, 2, L + 2 * R, L + 2 * R), dtype=np.float32)
    cells = position_to_cell(poi_xy, L)
    env_idx = np.repeat(np.arange(E), poi_xy.shape[1])
    np.add.at(pad[:, 0], (env_idx, cells[..., 0].ravel() + R, cells[..., 1].ravel() + R),
              poi_data.ravel().astype(np.float32))
    pad[:, 1] = 1.0
    pad[:, 1, R:R + L, R:R + L] = grid
    return pad


def _satellite_rasters(cfg: EnvConfig, poi_xy, poi_data, grid) -> np.ndarray:
    E, L, Ls = len(grid), cfg.map_size, cfg.satellite_size
    sat = np.zeros((E, 2, Ls, Ls), dtype=np.float32)
    blocks = cell_to_block(position_to_cell(poi_xy, L), L, Ls)
    env_idx = np.repeat(np.arange(E), poi_xy.shape[1])
    np.add.at(sat[:, 0], (env_idx, blocks[..., 0].ravel(), blocks[..., 1].ravel()),
              poi_data.ravel().astype(np.float32))
    starts = np.searchsorted(cell_to_block(np.arange(L), L, Ls), np.arange(Ls))
    sums = np.add.reduceat(np.add.reduceat(grid.astype(np.float64), starts, axis=1), starts, axis=2)
    sizes = np.diff(np.append(starts, L))
    sat[:, 1] = sums / (sizes[:, None] * sizes[None, :])
    return sat
