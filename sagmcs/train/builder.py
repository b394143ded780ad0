"""One builder of a training run's parts, the same wherever they run (Acme's builder pattern): the
serial trainer (``sagmcs.train.serial``) makes them all in one process, the service
(``services.actors``) makes each in the Ray actor that runs it. The config goes in once; the env,
network, learner, acting policy, replay and its rate limiter come out.

    builder = Builder(cfg)
    learner = builder.make_learner()                  # soft-Q / temperature updates
    actor = builder.make_actor(seed=1)                # ε-greedy or soft acting network
    env = builder.make_env()                          # services.envs_per_actor batched worlds
    replay = builder.make_replay(cfg.replay.capacity, seed=2)
    limiter = builder.make_rate_limiter()             # replay.samples_per_insert
    episodes, final = play_episodes(env, actor, seed, builder.recurrent_size)
"""

from __future__ import annotations

import numpy as np
import torch

from sagmcs.config import Config
from sagmcs.core import Learner
from sagmcs.env.batched import SagMcsEnv
from sagmcs.learning.actor import NetworkActor
from sagmcs.learning.learner import make_learner
from sagmcs.models import build_model, recurrent_size
from sagmcs.replay import CompactReplay, RateLimiter
from sagmcs.rollout import evaluate_policy


class Builder:
    """The parts of a run of ``cfg``; each ``make_*`` call makes a new one."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.recurrent_size = recurrent_size(cfg.model)
        """Width of the recurrent state a replay stores per UAV-step (0: none)."""

    def make_env(self, num_envs: int | None = None, seed: int = 0) -> SagMcsEnv:
        """``num_envs`` batched worlds (None: ``services.envs_per_actor``), re-seeded by every
        reset."""
        n = self.cfg.services.envs_per_actor if num_envs is None else num_envs
        return SagMcsEnv(self.cfg.env, self.cfg.reward, num_envs=n, seed=seed)

    def make_network(self) -> torch.nn.Module:
        return build_model(self.cfg.model, self.cfg.env)

    def make_learner(self) -> Learner:
        return make_learner(self.cfg)

    def make_actor(self, seed: int | None, mode: str = "train",
                   network: torch.nn.Module | None = None) -> NetworkActor:
        """The acting policy on a network of its own (or ``network``); weights come with
        ``load_weights``."""
        return NetworkActor(self.cfg, network if network is not None else self.make_network(),
                            seed=seed, mode=mode)

    def make_replay(self, capacity_steps: int, seed: int = 0) -> CompactReplay:
        return CompactReplay(self.cfg.env, capacity_steps, self.recurrent_size, seed=seed)

    def make_rate_limiter(self, min_size: int | None = None,
                          error_buffer: float | None = None) -> RateLimiter:
        """The replay ratio ``replay.samples_per_insert``: sampling waits for ``min_size`` steps
        (None: ``replay.min_size``, at least a batch) and keeps within ``error_buffer`` samples of
        the ratio (None: a batch, the serial trainer's, asked after every inserted batch)."""
        cfg = self.cfg
        batch = cfg.learning.batch_size
        return RateLimiter(max(cfg.replay.min_size, batch) if min_size is None else min_size,
                           cfg.replay.samples_per_insert,
                           batch if error_buffer is None else error_buffer)


def evaluate_network(cfg: Config, weights: dict[str, torch.Tensor], alpha: float,
                     episodes: int, seed: int, dropout: float | None = None,
                     recorder_factory=None, on_step=None) -> dict[str, np.ndarray]:
    """Final metrics of the greedy-free (ε = 0) policy given by ``weights`` on fixed seeds."""
    builder = Builder(cfg)
    network = builder.make_network()

    def make_actor(env: SagMcsEnv) -> NetworkActor:
        actor = builder.make_actor(seed, mode="eval", network=network)
        actor.load_weights(weights, version=0, alpha=alpha)
        return actor

    return evaluate_policy(cfg, make_actor, episodes, seed=seed, dropout=dropout,
                           recorder_factory=recorder_factory, on_step=on_step)


__all__ = ["Builder", "evaluate_network"]
