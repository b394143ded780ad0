"""Learning from demonstrations (DQfD, Hester et al. 2018), an option off in the paper preset.

A share of every acting batch is flown by the greedy heuristic while the network still runs on
those envs (so their stored hidden states are the network's own). Their episodes live in a second,
smaller replay that the policy's episodes never evict, and each learner batch mixes both:

    demo = Demonstrations(cfg, env, hidden_size)         # None-safe: demo.enabled
    episodes, _ = play_episodes(env, demo.wrap(actor), seed, hidden_size, version)
    ours, theirs = demo.split(episodes)                   # episodes of the policy, of greedy
    batch = demo.sample(replay, batch_size, rng, n_step, gamma)   # with a (B,) "demo" mask
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sagmcs.config import Config
from sagmcs.policies import GreedyPolicy
from sagmcs.replay import CompactReplay, concat_batches


class _Demonstrated:
    """A policy whose demo envs are flown by the demonstrator; the network still runs on them."""

    def __init__(self, policy, demo: "Demonstrations"):
        self.policy, self.demo = policy, demo

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs, info) -> np.ndarray:
        return self.demo.override(self.policy.act(obs, info), obs, info)

    def hidden_numpy(self, num_envs: int, num_agents: int):
        return self.policy.hidden_numpy(num_envs, num_agents)


def demo_env_count(num_envs: int, fraction: float) -> int:
    """Envs of an acting batch flown by the demonstrator: round(E·fraction), at least 1 when the
    fraction is positive, at most E − 1 so that the policy always acts somewhere."""
    if fraction <= 0:
        return 0
    return int(min(max(round(num_envs * fraction), 1), max(num_envs - 1, 0)))


class Demonstrations:
    """The demonstrator, its replay and the batch mix of ``cfg.learning.demo_fraction``."""

    def __init__(self, cfg: Config, env, hidden_size: int, seed: int = 0):
        ln = cfg.learning
        self.fraction = ln.demo_fraction
        self.num_demo_envs = demo_env_count(env.num_envs, self.fraction)
        self.enabled = self.num_demo_envs > 0
        self.policy = GreedyPolicy(env) if self.enabled else None
        capacity = max(cfg.env.episode_length, round(cfg.replay.capacity * self.fraction))
        self.replay = CompactReplay(cfg.env, capacity, hidden_size, seed=seed) if self.enabled else None

    def override(self, actions: np.ndarray, obs, info) -> np.ndarray:
        """The policy's actions (E, U) with the demo envs' rows replaced by the demonstrator's."""
        if not self.enabled:
            return actions
        actions = np.array(actions, copy=True)
        n = self.num_demo_envs
        actions[:n] = self.policy.act(obs, info)[:n]
        return actions

    def wrap(self, policy):
        """``policy`` with the demo envs' actions replaced (``policy`` itself when disabled)."""
        return _Demonstrated(policy, self) if self.enabled else policy

    def split(self, episodes: list) -> tuple[list, list]:
        """(episodes of the policy, episodes of the demonstrator); the demonstrator's go into its
        replay here."""
        n = self.num_demo_envs
        for episode in episodes[:n]:
            self.replay.add(episode)
        return episodes[n:], episodes[:n]

    def ready(self, batch_size: int) -> bool:
        return not self.enabled or len(self.replay) >= self.demo_rows(batch_size)

    def demo_rows(self, batch_size: int) -> int:
        return max(1, round(batch_size * self.fraction)) if self.enabled else 0

    def sample(self, replay: CompactReplay, batch_size: int, rng: np.random.Generator,
               n_step: int = 1, gamma: float = 1.0) -> dict[str, Any]:
        """``batch_size`` transitions, the last ``demo_rows`` of them demonstrated; the batch's
        ``demo`` (B,) bool marks those."""
        k = self.demo_rows(batch_size)
        ours = replay.sample(batch_size - k, rng, n_step, gamma)
        theirs = self.replay.sample(k, rng, n_step, gamma)
        batch = concat_batches([ours, theirs])
        batch["demo"] = np.arange(batch_size) >= batch_size - k
        return batch
