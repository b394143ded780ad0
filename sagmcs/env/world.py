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
    """Discs and rectangles rasterised by cell centre; none may cover a protected cell.

    A cell (i, j) is obstacle when its centre (i + ½, j + ½) lies in a shape. Shapes covering a
    protected cell are redrawn (up to 100 rounds, then dropped)."""
    L, s = cfg.map_size, cfg.scale
    centres = protected + 0.5                                              # (P, 2)
    grid = np.zeros((L, L), dtype=bool)

    def draw_discs(n):
        return np.column_stack([rng.uniform(0, L, (n, 2)), rng.uniform(*cfg.disc_radius_range, n) * s])

    def draw_rects(n):
        return np.column_stack([rng.uniform(0, L, (n, 2)), rng.uniform(*cfg.rect_side_range, (n, 2)) * s])

    def disc_hits(d):
        return (((centres[None] - d[:, None, :2]) ** 2).sum(-1) <= d[:, 2, None] ** 2).any(-1)

    def rect_hits(r):
        rel = centres[None] - r[:, None, :2]
        return ((rel >= 0) & (rel <= r[:, None, 2:4])).all(-1).any(-1)

    discs = _redraw(draw_discs, disc_hits, cfg.num_disc_obstacles)
    rects = _redraw(draw_rects, rect_hits, cfg.num_rect_obstacles)

    if len(discs):
        reach = int(np.ceil(cfg.disc_radius_range[1] * s)) + 1
        off = np.arange(-reach, reach + 1)
        cx = np.floor(discs[:, 0, None, None]).astype(np.int64) + off[None, :, None]
        cy = np.floor(discs[:, 1, None, None]).astype(np.int64) + off[None, None, :]
        inside = ((cx + 0.5 - discs[:, 0, None, None]) ** 2 + (cy + 0.5 - discs[:, 1, None, None]) ** 2
                  <= discs[:, 2, None, None] ** 2)
        _paint(grid, cx, cy, inside)
    if len(rects):
        reach = int(np.ceil(cfg.rect_side_range[1] * s)) + 1
        off = np.arange(reach + 1)
        x0 = np.ceil(rects[:, 0] - 0.5).astype(np.int64)
        y0 = np.ceil(rects[:, 1] - 0.5).astype(np.int64)
        cx = x0[:, None, None] + off[None, :, None]
        cy = y0[:, None, None] + off[None, None, :]
        inside = ((cx + 0.5 <= (rects[:, 0] + rects[:, 2])[:, None, None])
                  & (cy + 0.5 <= (rects[:, 1] + rects[:, 3])[:, None, None]))
        _paint(grid, cx, cy, inside)
    return grid


def _redraw(draw, hits, n: int) -> np.ndarray:
    shapes = draw(n)
    for _ in range(100):
        bad = hits(shapes) if len(shapes) else np.zeros(0, bool)
        if not bad.any():
            return shapes
        shapes[bad] = draw(int(bad.sum()))
    return shapes[~hits(shapes)]


def _paint(grid: np.ndarray, cx: np.ndarray, cy: np.ndarray, inside: np.ndarray) -> None:
    L = grid.shape[0]
    cx, cy = np.broadcast_arrays(cx, cy)
    keep = inside & (cx >= 0) & (cx < L) & (cy >= 0) & (cy < L)
    grid[cx[keep], cy[keep]] = True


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
    """U distinct free cells, uniform inside [0.1L, 0.9L]², each UAV uniform within its cell."""
    L, U = cfg.map_size, cfg.num_uavs
    lo, hi = int(np.ceil(0.1 * L)), int(np.floor(0.9 * L))
    for _ in range(20):  # rejection sampling keeps the draw uniform over free cells
        cand = rng.integers(lo, hi, (4 * U + 8, 2))
        cand = cand[~grid[cand[:, 0], cand[:, 1]]]
        _, first = np.unique(cand[:, 0] * L + cand[:, 1], return_index=True)
        if len(first) >= U:
            cells = cand[np.sort(first)[:U]]
            break
    else:
        free = np.argwhere(~grid[lo:hi, lo:hi]) + lo
        if len(free) < U:
            raise ValueError(f"env.num_uavs: {U} UAVs but only {len(free)} free start cells")
        cells = free[rng.choice(len(free), U, replace=False)]
    return cells + rng.uniform(0.0, 1.0, (U, 2))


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
    member = (cell_to_block(np.arange(L), L, Ls)[None, :] == np.arange(Ls)[:, None])
    member = member.astype(np.float32)                       # (Ls, L): cell i lies in block b
    sums = member @ grid.astype(np.float32) @ member.T       # obstacle cells per block
    sizes = member.sum(1)
    sat[:, 1] = sums / (sizes[:, None] * sizes[None, :])
    return sat
