"""Actions, flight dynamics, collisions, communication and the energy model (DESIGN §1.2–1.4).
Every function works on whole batches: positions (E, U, 2), actions (E, U)."""

from __future__ import annotations

import numpy as np

from sagmcs.config import EnergyConfig, EnvConfig

NUM_ACTIONS = 17
_angles = np.arange(8) * np.pi / 4
#: thrust magnitude f per action: 0 = hover, 1–8 half thrust, 9–16 full thrust.
ACTION_THRUST = np.concatenate([[0.0], np.full(8, 0.5), np.full(8, 1.0)])
#: unit thrust direction per action, angle kπ/4 for k = (action − 1) mod 8.
ACTION_DIRECTION = np.concatenate([[[0.0, 0.0]], np.stack([np.cos(_angles), np.sin(_angles)], 1),
                                   np.stack([np.cos(_angles), np.sin(_angles)], 1)])
ACTION_DIRECTION[np.abs(ACTION_DIRECTION) < 1e-12] = 0.0


def thrust(accel: float, actions) -> np.ndarray:
    """The thrust vector (…, 2) of each action, in cells per step²."""
    return (ACTION_THRUST[actions] * accel)[..., None] * ACTION_DIRECTION[actions]


def fly(v, push, drag: float, speed_limit: float):
    """(v', displacement) of one step from velocity ``v`` and thrust ``push`` (…, 2): drag, thrust,
    the speed clamped to the limit, uniform acceleration. Only arithmetic, so it runs on numpy
    arrays and torch tensors alike (the action shield flies the 17 moves in torch)."""
    v_new = (1.0 - drag) * v + push
    speed = (v_new * v_new).sum(-1, keepdims=True) ** 0.5
    v_new = v_new * (speed_limit / speed.clip(min=speed_limit))     # × 1 below the limit
    return v_new, 0.5 * (v + v_new)


def integrate(cfg: EnvConfig, v: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity after the action and the displacement over the step (uniform acceleration)."""
    return fly(v, thrust(cfg.accel, actions), cfg.drag, cfg.speed_limit)


def blocked(grid: np.ndarray, points: np.ndarray) -> np.ndarray:
    """True where a point (E, …, 2) lies outside [0, L)² or in an obstacle cell of its env."""
    E, L = grid.shape[0], grid.shape[1]
    outside = ((points < 0.0) | (points >= L)).any(-1)
    cells = np.clip(np.floor(points).astype(np.int64), 0, L - 1)
    env_idx = np.arange(E).reshape((E,) + (1,) * (points.ndim - 2))
    return outside | grid[env_idx, cells[..., 0], cells[..., 1]]


def move(cfg: EnvConfig, grid: np.ndarray, xy: np.ndarray, v: np.ndarray,
         actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Apply actions (E, U[, n]) to positions/velocities (E, U[, n], 2) in worlds ``grid``.

    A step whose end point or midpoint is off the map or in an obstacle is undone: the UAV stays,
    its velocity becomes 0 and its collision flag is set. Returns (xy', v', collision)."""
    v_new, disp = integrate(cfg, v, actions)
    end = xy + disp
    collision = blocked(grid, end) | blocked(grid, xy + 0.5 * disp)
    hit = collision[..., None]
    return np.where(hit, xy, end), np.where(hit, 0.0, v_new), collision


def rotor_power(cfg: EnergyConfig, speed: np.ndarray) -> np.ndarray:
    """P_T(v) of eq. 5 with v in m/s. Hovering is flight at v_h: speeds below v_h pay P_T(v_h)."""
    v = np.maximum(speed, cfg.hover_speed)
    rho = cfg.air_density
    return 0.5 * cfg.drag_coefficient * cfg.front_area * rho * v ** 3 + cfg.weight ** 2 / (
        rho * cfg.width ** 2 * v)


def step_energy(cfg: EnergyConfig, speed: np.ndarray) -> np.ndarray:
    """e(v) = e0 + η_e·P_T(v) with η_e = hover_extra / P_T(v_h), so hovering costs
    e0 + hover_extra (1.0 by default)."""
    eta = cfg.hover_extra / rotor_power(cfg, np.asarray(cfg.hover_speed))
    return cfg.e0 + eta * rotor_power(cfg, speed)


def adjacency(xy: np.ndarray, comm_radius: float, keep: np.ndarray) -> np.ndarray:
    """(E, U, U) bool: links within R_comm whose ``keep`` draw survived; symmetric, unit diagonal.

    ``keep`` (E, U, U) bool is read above the diagonal only, so each undirected link drops once."""
    dx = xy[:, :, None, 0] - xy[:, None, :, 0]
    dy = xy[:, :, None, 1] - xy[:, None, :, 1]
    close = dx * dx + dy * dy <= comm_radius * comm_radius
    upper = np.triu(keep, 1)
    links = close & (upper | upper.transpose(0, 2, 1))
    U = xy.shape[1]
    links[:, np.arange(U), np.arange(U)] = True
    return links
