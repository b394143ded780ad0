"""PettingZoo ``ParallelEnv`` adapter over one SAG-MCS env (DESIGN §1.8).

    env = sagmcs.parallel_env("tiny", seed=0)
    obs, infos = env.reset()
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)
    infos["uav_0"]["final_metrics"]      # reward, cfe, coverage, fairness, energy + diagnostics

Agents are ``uav_0`` … ``uav_{U-1}``. Each observation is a dict ``{"local", "global", "self"}``
equal to the batched env's ``local[0, i]``, ``global_view(obs)[0, i]`` and ``self[0, i]``. No agent
ever terminates; all truncate together at t = T, after which ``agents`` is empty until ``reset``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sagmcs.config import Config, EnvConfig
from sagmcs.env.batched import SagMcsEnv, resolve_config
from sagmcs.env.observe import global_view
from sagmcs.env.physics import NUM_ACTIONS


class SagMcsParallelEnv(ParallelEnv):
    """One SAG-MCS world as a PettingZoo parallel env (a thin view over ``SagMcsEnv`` with E = 1)."""

    metadata = {"render_modes": ["rgb_array"], "name": "sagmcs_v0", "is_parallelizable": True}

    def __init__(self, preset_or_config: str | Config | EnvConfig = "paper", seed: int | None = None,
                 render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        self.config: Config = resolve_config(preset_or_config)
        self.render_mode = render_mode
        self._env = SagMcsEnv(self.config.env, self.config.reward, num_envs=1, seed=seed)
        cfg = self.config.env
        U, S, Ls = cfg.num_uavs, cfg.window, cfg.satellite_size
        self.possible_agents: list[str] = [f"uav_{i}" for i in range(U)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        # One space object per agent, returned as-is on every call (seeding relies on it).
        self.observation_spaces = {
            a: spaces.Dict({
                "local": spaces.Box(0.0, np.inf, (3, S, S), np.float32),
                "global": spaces.Box(-1.0, np.inf, (3, Ls, Ls), np.float32),
                "self": spaces.Box(-1.0, 1.0, (cfg.self_dim,), np.float32),
            })
            for a in self.possible_agents
        }
        self.action_spaces = {a: spaces.Discrete(NUM_ACTIONS) for a in self.possible_agents}
        self._last_info: dict | None = None

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Dict:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    @property
    def batched_env(self) -> SagMcsEnv:
        """The underlying batched env (num_envs = 1)."""
        return self._env

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self._env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._last_info = info
        return self._observations(obs), self._infos(info)

    def step(self, actions: dict[str, Any]):
        if self._last_info is None:
            raise ValueError("call reset() before step()")
        if not self.agents:
            raise ValueError("step: the episode is over (all agents truncated); call reset() first")
        arr = self._check_actions(actions)
        obs, reward, terminated, truncated, info = self._env.step(arr[None])
        self._last_info = info
        agents = self.agents
        rewards = {a: float(reward[0, self._index[a]]) for a in agents}
        term, trunc = bool(terminated[0]), bool(truncated[0])
        terminations = {a: term for a in agents}
        truncations = {a: trunc for a in agents}
        observations = self._observations(obs)
        infos = self._infos(info)
        if term or trunc:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass "
                                  "render_mode='rgb_array' to the constructor")
            return None
        if self._last_info is None:
            raise ValueError("call reset() before render()")
        try:
            from sagmcs.env.render import render_frame
        except ImportError as exc:  # pragma: no cover - depends on the rendering module
            raise NotImplementedError(f"rendering is unavailable: {exc}") from exc
        return render_frame(self._env, self._last_info)

    def close(self) -> None:
        pass

    # ------------------------------------------------------------------ internals
    def _check_actions(self, actions: dict[str, Any]) -> np.ndarray:
        if not isinstance(actions, dict):
            raise ValueError(f"actions: expected a dict agent -> action, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self._index or a not in self.agents]
        if unknown:
            raise ValueError(f"actions: unknown or inactive agents {sorted(map(str, unknown))}; "
                             f"active agents are {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions: missing actions for agents {missing}")
        out = np.empty(len(self.possible_agents), dtype=np.int64)
        for a in self.agents:
            v = np.asarray(actions[a])
            if v.ndim != 0 or v.dtype == bool or not np.issubdtype(v.dtype, np.integer):
                raise ValueError(f"actions[{a!r}]: expected an integer scalar, got {actions[a]!r}")
            if not 0 <= int(v) < NUM_ACTIONS:
                raise ValueError(f"actions[{a!r}]: expected a value in 0..{NUM_ACTIONS - 1}, "
                                 f"got {int(v)}")
            out[self._index[a]] = int(v)
        return out

    def _observations(self, obs: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        local, glob, own = obs["local"][0], global_view(obs)[0], obs["self"][0]
        return {a: {"local": local[i], "global": glob[i], "self": own[i]}
                for a, i in self._index.items()}

    def _infos(self, info: dict) -> dict[str, dict[str, Any]]:
        adjacency = np.asarray(info["adjacency"][0], dtype=bool)
        battery, energy = info["battery"][0], info["energy"][0]
        collision, charging = info["collision"][0], info["charging"][0]
        covered = int(np.count_nonzero(info["covered"][0]))
        final = info.get("final_metrics")
        out = {}
        for a, i in self._index.items():
            d = {"adjacency": adjacency[i].copy(), "battery": float(battery[i]),
                 "energy": float(energy[i]), "collision": bool(collision[i]),
                 "charging": bool(charging[i]), "covered_pois": covered}
            if final is not None:
                d["final_metrics"] = {k: float(np.asarray(v)[0]) for k, v in final.items()}
            out[a] = d
        return out
