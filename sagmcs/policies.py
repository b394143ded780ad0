"""Reference policies that need no learning: the floor every learned policy must beat.

    policy = make_policy("greedy", env, seed=0)
    obs, info = env.reset()
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
"""

from __future__ import annotations

import numpy as np

from sagmcs.core import Policy
from sagmcs.env.batched import SagMcsEnv
from sagmcs.env.physics import NUM_ACTIONS, move
from sagmcs.env.reward import coverage

#: Moves the greedy policy considers: the eight half-thrust directions (hover only when all collide).
GREEDY_CANDIDATES = np.arange(1, 9)
LOW_BATTERY = 0.3


class RandomPolicy(Policy):
    """Uniform over the 17 actions, independently per UAV and step."""

    def __init__(self, env: SagMcsEnv, seed: int | None = None):
        self.shape = (env.num_envs, env.num_agents)
        self.rng = np.random.default_rng(seed)

    def act(self, obs, info) -> np.ndarray:
        return self.rng.integers(0, NUM_ACTIONS, self.shape)


class GreedyPolicy(Policy):
    """Each UAV heads for the nearest PoI not covered by another UAV at half thrust (the
    energy-optimal cruise) and returns to the nearest station below 30 % battery.

    Of the eight half-thrust moves it takes the one whose predicted end point is closest to its
    target without colliding (a one-step look-ahead through the env's own dynamics), so near its
    target it circles at cruising speed instead of hovering (hovering costs the most energy); it
    hovers only when every move would collide or it has no target.
    It reads the true world and state: a privileged heuristic, not a partially observing agent."""

    def __init__(self, env: SagMcsEnv, seed: int | None = None):
        self.env = env

    def act(self, obs, info) -> np.ndarray:
        env, cfg = self.env, self.env.cfg
        world, state = env.world, env.state
        xy, battery = state.uav_xy, state.battery
        E, U = battery.shape

        cov = coverage(xy, battery > 0, world.poi_xy, cfg.r_cov)              # (E, U, K)
        by_others = (cov.sum(1, keepdims=True) - cov) > 0
        diff = world.poi_xy[:, None] - xy[:, :, None]                         # (E, U, K, 2)
        dist = np.sqrt((diff ** 2).sum(-1))
        dist = np.where(by_others, np.inf, dist)
        k = dist.argmin(-1)
        has_target = np.isfinite(np.take_along_axis(dist, k[..., None], -1)[..., 0])
        target = np.take_along_axis(world.poi_xy, k[..., None], axis=1)       # (E, U, 2)

        sdiff = world.station_xy[:, None] - xy[:, :, None]
        sdist = (sdiff ** 2).sum(-1)
        station = np.take_along_axis(world.station_xy, sdist.argmin(-1)[..., None], axis=1)
        low = battery < LOW_BATTERY
        target = np.where(low[..., None], station, target)
        has_target |= low

        n = len(GREEDY_CANDIDATES)
        cand = np.broadcast_to(GREEDY_CANDIDATES, (E, U, n))
        end, _, hit = move(cfg, world.obstacle_grid, np.repeat(xy[:, :, None], n, 2),
                           np.repeat(state.uav_v[:, :, None], n, 2), cand)
        score = np.sqrt(((end - target[:, :, None]) ** 2).sum(-1)) + 1e6 * hit
        best = np.where(hit.all(-1), 0, GREEDY_CANDIDATES[score.argmin(-1)])
        return np.where(has_target, best, 0).astype(np.int64)


POLICIES = {"random": RandomPolicy, "greedy": GreedyPolicy}


def make_policy(name: str, env: SagMcsEnv, seed: int | None = None) -> Policy:
    if name not in POLICIES:
        raise ValueError(f"policy: unknown policy {name!r}; choose one of {', '.join(POLICIES)}")
    return POLICIES[name](env, seed=seed)
