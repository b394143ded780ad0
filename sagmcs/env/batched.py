"""The batched SAG-MCS environment: E envs × U UAVs stepped together in numpy.

    env = make_env("paper", num_envs=64, seed=0)
    obs, info = env.reset()
    while True:
        obs, reward, terminated, truncated, info = env.step(actions)   # actions (E, U) ints 0..16
        if truncated.all():
            metrics = info["final_metrics"]                             # (E,) arrays
            break
    obs, info = env.reset()                                             # no hidden autoreset

All envs share the step counter and truncate together at T; the end of an episode is a truncation,
so value targets bootstrap through it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sagmcs.config import Config, EnvConfig, RewardConfig, load_config
from sagmcs.env import physics
from sagmcs.env.metrics import MetricTracker
from sagmcs.env.observe import State, observe, satellite_cells
from sagmcs.env.reward import (RewardTerms, coverage, nearest_station, reward, shaping_enabled,
                               shaping_potential)
from sagmcs.env.world import World, generate_worlds


class SagMcsEnv:
    """Batched SAG-MCS. ``world`` and ``state`` are read-only views of the current episode."""

    def __init__(self, env_cfg: EnvConfig, reward_cfg: RewardConfig, num_envs: int = 1,
                 seed: int | None = None):
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs: expected an integer >= 1, got {num_envs!r}")
        self.cfg = env_cfg
        self.reward_cfg = reward_cfg
        self.num_envs = int(num_envs)
        self.num_agents = env_cfg.num_uavs
        self._rngs = self._spawn(seed)
        self._world: World | None = None
        self._state: State | None = None
        self._tracker: MetricTracker | None = None
        self.last_terms: RewardTerms | None = None
        self._potential: np.ndarray | None = None

    # ------------------------------------------------------------------ public API
    @property
    def world(self) -> World:
        self._require_reset()
        return self._world

    @property
    def state(self) -> State:
        self._require_reset()
        return self._state

    def reset(self, seed: int | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """New worlds for every env. A seed re-seeds all envs (env i uses child i of the seed)."""
        if seed is not None:
            self._rngs = self._spawn(seed)
        world, start_xy = generate_worlds(self.cfg, self._rngs)
        E, U = self.num_envs, self.num_agents
        self._world = world
        self._state = self._freeze(State(uav_xy=start_xy, uav_v=np.zeros((E, U, 2)),
                                         battery=np.ones((E, U)),
                                         sat_cell=satellite_cells(self.cfg, start_xy), t=0))
        self._tracker = MetricTracker(world.poi_data, U)
        self._potential = self._shaping_potential(start_xy, self._state.battery)
        links = physics.adjacency(start_xy, self.cfg.r_comm, self._draw_keep())
        cov = coverage(start_xy, np.ones((E, U), bool), world.poi_xy, self.cfg.r_cov)
        info = {"adjacency": links, "covered": cov.any(1), "energy": np.zeros((E, U)),
                "battery": self._state.battery.copy(), "collision": np.zeros((E, U), bool),
                "charging": np.zeros((E, U), bool)}
        return observe(self.cfg, world, self._state), info

    def step(self, actions) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = self._check_actions(actions)
        cfg, world, s = self.cfg, self._world, self._state

        # Flight and collisions.
        xy, v, collision = physics.move(cfg, world.obstacle_grid, s.uav_xy, s.uav_v, actions)
        speed = np.sqrt((v * v).sum(-1)) * cfg.meters_per_cell
        energy = physics.step_energy(cfg.energy, speed)

        # Battery: a UAV that began the step with charge senses; charging refills for the next step.
        active = s.battery > 0.0
        battery_after = np.maximum(s.battery - energy / cfg.battery_capacity, 0.0)
        station_dist = nearest_station(xy, world.station_xy)
        charging = station_dist <= cfg.r_charge
        battery_next = np.where(charging, 1.0, battery_after)

        # Communication, coverage and reward.
        links = physics.adjacency(xy, cfg.r_comm, self._draw_keep())
        cov = coverage(xy, active, world.poi_xy, cfg.r_cov)
        terms = reward(self.reward_cfg, cov, world.poi_data, links, station_dist, cfg.map_size,
                       charging, energy, battery_after, active, collision)
        covered = cov.any(1)
        if self._potential is not None:
            potential = self._shaping_potential(xy, battery_next, station_dist)
            terms = replace(terms, shaping=self.reward_cfg.shaping_discount * potential
                            - self._potential)
            self._potential = potential
        self._tracker.update(covered, energy, terms.total, terms, drained=~active,
                             collision=collision, charging=charging)
        self.last_terms = terms

        t = s.t + 1
        sat_cell = satellite_cells(cfg, xy) if t % cfg.satellite_period == 0 else s.sat_cell
        self._state = self._freeze(State(uav_xy=xy, uav_v=v, battery=battery_next,
                                         sat_cell=sat_cell, t=t))
        done = t >= cfg.episode_length
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.full(self.num_envs, done)
        info = {"adjacency": links, "covered": covered, "energy": energy,
                "battery": battery_next.copy(), "collision": collision, "charging": charging}
        if done:
            info["final_metrics"] = self._tracker.result()
        return observe(cfg, world, self._state), terms.learning, terminated, truncated, info

    def metrics(self) -> dict[str, np.ndarray]:
        """The metrics of the running episode so far (at t ≥ 1)."""
        self._require_reset()
        if self._tracker.t == 0:
            raise ValueError("metrics: no step taken yet in this episode")
        return self._tracker.result()

    # ------------------------------------------------------------------ internals
    def _shaping_potential(self, xy: np.ndarray, battery: np.ndarray,
                           station_dist: np.ndarray | None = None) -> np.ndarray | None:
        if not shaping_enabled(self.reward_cfg):
            return None
        if station_dist is None:
            station_dist = nearest_station(xy, self._world.station_xy)
        return shaping_potential(self.reward_cfg, battery, station_dist, self.cfg.map_size)

    def _spawn(self, seed: int | None) -> list[np.random.Generator]:
        if seed is not None and (int(seed) != seed or seed < 0):
            raise ValueError(f"seed: expected a non-negative integer or None, got {seed!r}")
        children = np.random.SeedSequence(seed).spawn(self.num_envs)
        return [np.random.Generator(np.random.PCG64(c)) for c in children]

    def _draw_keep(self) -> np.ndarray:
        """Per-env link survival draws (E, U, U); each env uses its own generator."""
        U, p = self.num_agents, self.cfg.comm_dropout
        return np.stack([rng.random((U, U)) >= p for rng in self._rngs])

    @staticmethod
    def _freeze(state: State) -> State:
        for name in ("uav_xy", "uav_v", "battery", "sat_cell"):
            getattr(state, name).flags.writeable = False
        return state

    def _require_reset(self) -> None:
        if self._state is None:
            raise ValueError("call reset() before using the environment")

    def _check_actions(self, actions) -> np.ndarray:
        self._require_reset()
        if self._state.t >= self.cfg.episode_length:
            raise ValueError(f"step: the episode ended at t = {self._state.t} (truncated); "
                             "call reset() first")
        arr = np.asarray(actions)
        shape = (self.num_envs, self.num_agents)
        if arr.shape != shape:
            raise ValueError(f"actions: expected shape {shape} (num_envs, num_uavs), got {arr.shape}")
        if arr.dtype == bool or not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"actions: expected an integer dtype, got {arr.dtype}")
        if arr.size and (arr.min() < 0 or arr.max() >= physics.NUM_ACTIONS):
            raise ValueError(f"actions: expected values in 0..{physics.NUM_ACTIONS - 1}, got "
                             f"min {arr.min()} max {arr.max()}")
        return arr.astype(np.int64, copy=False)


def resolve_config(preset_or_config: str | Config | EnvConfig, **env_overrides) -> Config:
    """A validated Config from a preset name, a file path or a Config (or EnvConfig)."""
    if isinstance(preset_or_config, EnvConfig):
        preset_or_config = replace(load_config("paper"), env=preset_or_config)
    cfg = load_config(preset_or_config)
    if env_overrides:
        cfg = load_config(cfg, [f"env.{k}={v}" for k, v in env_overrides.items()])
    return cfg


def make_env(preset_or_config: str | Config | EnvConfig = "paper", num_envs: int = 1,
             seed: int | None = None) -> SagMcsEnv:
    """The batched environment for a preset name (``paper``, ``small``, ``tiny``), a config file
    or a Config."""
    cfg = resolve_config(preset_or_config)
    return SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=seed)
