"""Observations as a pure function of (static world, dynamic state) (DESIGN §1.5).

The replay storage re-renders observations from stored states with these same functions."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from sagmcs.config import EnvConfig
from sagmcs.env.world import World, cell_to_block, position_to_cell


@dataclass(frozen=True)
class State:
    """The dynamic part of E envs at time t; observations depend on nothing else."""

    uav_xy: np.ndarray     # (E, U, 2) float64
    uav_v: np.ndarray      # (E, U, 2) float64, cells/step
    battery: np.ndarray    # (E, U) float64, φ in [0, 1]
    sat_cell: np.ndarray   # (E, U, 2) int64, each UAV's satellite block at the last snapshot
    t: int


def disc_mask(radius: int) -> np.ndarray:
    offsets = np.arange(-radius, radius + 1)
    return (offsets[:, None] ** 2 + offsets[None, :] ** 2 <= radius * radius).astype(np.float32)


@numba.njit(cache=True, nogil=True)
def _local_kernel_indexed(static: np.ndarray, disc: np.ndarray, cells: np.ndarray,
                          env_index: np.ndarray, out: np.ndarray) -> None:
    """Local windows of state e read from the rasters of world ``env_index[e]``."""
    E, U = cells.shape[0], cells.shape[1]
    S = disc.shape[0]
    R = S // 2
    for e in range(E):
        g = env_index[e]
        for u in range(U):
            cx, cy = cells[e, u, 0], cells[e, u, 1]
            for a in range(S):
                for b in range(S):
                    m = disc[a, b]
                    out[e, u, 0, a, b] = static[g, 0, cx + a, cy + b] * m
                    out[e, u, 1, a, b] = static[g, 1, cx + a, cy + b] * m
                    out[e, u, 2, a, b] = 0.0
            for w in range(U):
                if w != u:
                    a = cells[e, w, 0] - cx + R
                    b = cells[e, w, 1] - cy + R
                    if 0 <= a < S and 0 <= b < S and disc[a, b] > 0:
                        out[e, u, 2, a, b] = 1.0


@numba.njit(cache=True, nogil=True)
def _local_kernel(static: np.ndarray, disc: np.ndarray, cells: np.ndarray, out: np.ndarray) -> None:
    _local_kernel_indexed(static, disc, cells, np.arange(cells.shape[0]), out)


def _env_index(env_index, num_states: int, num_worlds: int) -> np.ndarray | None:
    """None (state e lives in world e) or a validated int64 array of num_states world indices."""
    if env_index is None:
        return None
    idx = np.ascontiguousarray(env_index, dtype=np.int64)
    if idx.shape != (num_states,):
        raise ValueError(f"env_index: expected shape ({num_states},), got {idx.shape}")
    if idx.size and (idx.min() < 0 or idx.max() >= num_worlds):
        raise ValueError(f"env_index: expected values in 0..{num_worlds - 1}, got min {idx.min()} "
                         f"max {idx.max()}")
    return idx


def local_view(cfg: EnvConfig, world: World, uav_xy: np.ndarray,
               env_index: np.ndarray | None = None) -> np.ndarray:
    """(E, U, 3, S, S) float32; [..., a, b] is the cell (cx − R + a, cy − R + b).

    ``env_index`` (E,) optionally maps state e to world ``env_index[e]`` (default: world e), so
    states of many episodes can be rendered against one stacked World without copying rasters."""
    cells = position_to_cell(uav_xy, cfg.map_size)
    E, U = cells.shape[:2]
    S = cfg.window
    out = np.empty((E, U, 3, S, S), dtype=np.float32)
    idx = _env_index(env_index, E, world.local_static.shape[0])
    if idx is None:
        _local_kernel(world.local_static, disc_mask(cfg.r_obs), np.ascontiguousarray(cells), out)
    else:
        _local_kernel_indexed(world.local_static, disc_mask(cfg.r_obs), np.ascontiguousarray(cells),
                              idx, out)
    return out


def satellite_cells(cfg: EnvConfig, uav_xy: np.ndarray) -> np.ndarray:
    return cell_to_block(position_to_cell(uav_xy, cfg.map_size), cfg.map_size, cfg.satellite_size)


def satellite_map(cfg: EnvConfig, world: World, sat_cell: np.ndarray,
                  env_index: np.ndarray | None = None) -> np.ndarray:
    """(E, 3, Ls, Ls) float32: PoI data, obstacle fraction, UAV count per block at the snapshot.
    ``env_index`` as in :func:`local_view`."""
    E, U = sat_cell.shape[:2]
    Ls = cfg.satellite_size
    out = np.empty((E, 3, Ls, Ls), dtype=np.float32)
    idx = _env_index(env_index, E, world.satellite_static.shape[0])
    out[:, :2] = world.satellite_static if idx is None else world.satellite_static[idx]
    flat = (np.arange(E)[:, None] * Ls + sat_cell[..., 0]) * Ls + sat_cell[..., 1]
    out[:, 2] = np.bincount(flat.ravel(), minlength=E * Ls * Ls).reshape(E, Ls, Ls)
    return out


def self_view(cfg: EnvConfig, world: World, state: State,
              env_index: np.ndarray | None = None) -> np.ndarray:
    """(E, U, 5 + 2C) float32: x/L, y/L, v/v_max, φ, then (Δx, Δy)/L to every station.
    ``env_index`` as in :func:`local_view`."""
    L = cfg.map_size
    E, U = state.battery.shape
    idx = _env_index(env_index, E, world.station_xy.shape[0])
    stations = world.station_xy if idx is None else world.station_xy[idx]
    delta = (stations[:, None, :, :] - state.uav_xy[:, :, None, :]) / L
    return np.concatenate([state.uav_xy / L, state.uav_v / cfg.speed_limit, state.battery[..., None],
                           delta.reshape(E, U, -1)], axis=-1).astype(np.float32)


def observe(cfg: EnvConfig, world: World, state: State,
            env_index: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The batched observation dict: local, satellite, satellite_cell and self.

    By default state e is observed in world e. With ``env_index`` (E,) ints, state e is observed in
    world ``env_index[e]`` (the replay renders sampled states of many stored episodes against one
    stacked World this way); ``state.t`` is not read."""
    idx = _env_index(env_index, state.battery.shape[0], world.local_static.shape[0])
    return {
        "local": local_view(cfg, world, state.uav_xy, idx),
        "satellite": satellite_map(cfg, world, state.sat_cell, idx),
        "satellite_cell": state.sat_cell.copy(),
        "self": self_view(cfg, world, state, idx),
    }


def global_view(obs: dict[str, np.ndarray]) -> np.ndarray:
    """Expand the shared satellite map to each agent's view (E, U, 3, Ls, Ls): channel 2 of the
    agent's own snapshot block holds −1."""
    sat, cell = obs["satellite"], obs["satellite_cell"]
    E, U = cell.shape[:2]
    view = np.repeat(sat[:, None], U, axis=1)
    e_idx, u_idx = np.meshgrid(np.arange(E), np.arange(U), indexing="ij")
    view[e_idx, u_idx, 2, cell[..., 0], cell[..., 1]] = -1.0
    return view
