"""Shared helpers for the environment tests: configs, hand-built worlds and forced env states.

The helpers are exposed as session-scoped fixtures that return plain functions, so hypothesis
tests can use them without the function-scoped-fixture health check.
"""

from __future__ import annotations

import numpy as np
import pytest

from sagmcs.config import load_config
from sagmcs.env.batched import SagMcsEnv
from sagmcs.env.metrics import MetricTracker
from sagmcs.env.observe import State, satellite_cells
from sagmcs.env.world import World, _local_rasters, _satellite_rasters


def config(preset: str = "tiny", **overrides):
    """A validated Config; ``overrides`` are ``section__field=value`` or ``field=value`` (env)."""
    items = []
    for key, value in overrides.items():
        path = key.replace("__", ".") if "__" in key else f"env.{key}"
        items.append(f"{path}={value}")
    return load_config(preset, items)


def build_world(env_cfg, poi_xy, poi_data, station_xy, grid) -> World:
    """A World from hand-made arrays. Each argument may be given for one env (no leading E axis)
    or for E envs; the rasters come from the same helpers the generator uses."""
    poi_xy = np.asarray(poi_xy, dtype=np.float64)
    if poi_xy.ndim == 2:
        poi_xy, poi_data = poi_xy[None], np.asarray(poi_data, dtype=np.float64)[None]
        station_xy, grid = np.asarray(station_xy, dtype=np.float64)[None], np.asarray(grid)[None]
    poi_data = np.asarray(poi_data, dtype=np.float64)
    station_xy = np.asarray(station_xy, dtype=np.float64)
    grid = np.asarray(grid, dtype=bool)
    L = env_cfg.map_size
    assert grid.shape[1:] == (L, L), (grid.shape, L)
    return World(poi_xy=poi_xy, poi_data=poi_data, station_xy=station_xy, obstacle_grid=grid,
                 local_static=_local_rasters(env_cfg, poi_xy, poi_data, grid),
                 satellite_static=_satellite_rasters(env_cfg, poi_xy, poi_data, grid))


def make_state(env_cfg, uav_xy, uav_v=None, battery=None, sat_cell=None, t=0) -> State:
    uav_xy = np.asarray(uav_xy, dtype=np.float64)
    if uav_xy.ndim == 2:
        uav_xy = uav_xy[None]
    E, U = uav_xy.shape[:2]
    uav_v = np.zeros((E, U, 2)) if uav_v is None else np.asarray(uav_v, np.float64).reshape(E, U, 2)
    battery = np.ones((E, U)) if battery is None else np.asarray(battery, np.float64).reshape(E, U)
    if sat_cell is None:
        sat_cell = satellite_cells(env_cfg, uav_xy)
    return State(uav_xy=uav_xy, uav_v=uav_v, battery=battery,
                 sat_cell=np.asarray(sat_cell, dtype=np.int64).reshape(E, U, 2), t=t)


def forced_env(cfg, world: World, state: State, seed: int = 0) -> SagMcsEnv:
    """A SagMcsEnv reset normally, then given a hand-made world and state (E and U must match
    the config's num_uavs and the world's batch)."""
    E, U = state.battery.shape
    assert U == cfg.env.num_uavs, (U, cfg.env.num_uavs)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=E, seed=seed)
    env.reset()
    env._world = world
    env._state = state
    env._tracker = MetricTracker(world.poi_data, U)   # metrics count from the forced state on
    return env


def empty_grid(env_cfg) -> np.ndarray:
    L = env_cfg.map_size
    return np.zeros((L, L), dtype=bool)


@pytest.fixture(scope="session")
def helpers():
    """Namespace of the helper functions above."""

    class H:
        pass

    h = H()
    h.config = config
    h.build_world = build_world
    h.make_state = make_state
    h.forced_env = forced_env
    h.empty_grid = empty_grid
    return h
