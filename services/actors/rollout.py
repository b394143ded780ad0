"""Rollout actors (DESIGN §4.1): :class:`RolloutActor` runs E batched envs and a
:class:`NetworkActor`; each ``run()`` call checks the weights store's version, pulls new weights
when it moved, plays one batch of whole episodes, stamps them with the version and sends them to
its replay shard in one call.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import ray

from sagmcs.rollout import play_episodes
from sagmcs.train.builder import Builder
from services.actors.faults import FaultPoint
from services.actors.weights import fetch_weights


@ray.remote(num_cpus=0.25, max_restarts=3, max_task_retries=0)
class RolloutActor:
    """One rollout actor: E = ``cfg.services.envs_per_actor`` envs, policy on CPU torch."""

    def __init__(self, cfg, index: int, insert_timeout: float = 5.0):
        import torch
        torch.set_num_threads(1)
        self.cfg, self.index = cfg, int(index)
        self.store = self.shard = None      # handed over with every run() call
        self.insert_timeout = float(insert_timeout)
        builder = Builder(cfg)
        self.hidden_size = builder.recurrent_size
        seed = int(np.random.SeedSequence([cfg.learning.seed, index, 0xAC7]).generate_state(1)[0])
        self.actor = builder.make_actor(seed)
        self.actor.version = -1
        self.env = builder.make_env()
        self.pending: list = []          # episodes whose insert timed out, sent first next time
        self.episodes = self.env_steps = self.batches = 0
        self.fault = FaultPoint("rollout")

    def pid(self) -> int:
        return os.getpid()

    def _refresh_weights(self) -> bool:
        found = fetch_weights(self.store, self.actor.version)
        if found is None:
            return False
        version, alpha, weights = found
        self.actor.load_weights(weights, version, alpha)
        return True

    def _insert_pending(self) -> bool:
        if not self.pending:
            return True
        try:
            ok = ray.get(self.shard.insert.remote(self.pending, self.insert_timeout),
                         timeout=self.insert_timeout + 30.0)
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
            ok = False       # the shard died or is restarting; keep the episodes, retry later
        if ok:
            self.pending = []
        return bool(ok)

    def run(self, seeds: list[int], progress: float, store, shard) -> dict[str, Any]:
        """Plays ``len(seeds)`` batches of E episodes (batch b resets with ``seeds[b]``) with the
        weights of ``store`` and sends them to ``shard``. Returns counts of what was played and
        stored in this call. A batch whose insert timed out (the learner lags) stays pending and
        goes out first next call; no new batch is played then.

        The handles come with each call rather than with the constructor: Ray keeps constructor
        arguments that hold actor handles in the object store, which a restart may not find
        (ray-project/ray#53727), and the driver always knows the current shard."""
        started = time.monotonic()
        self.fault.tick()
        self.store, self.shard = store, shard
        episodes = steps = 0
        stored = self._insert_pending()
        lags_version = []
        train_reward = train_cfe = None
        for seed in seeds if stored else ():
            self._refresh_weights()
            self.actor.set_progress(progress)
            version = max(self.actor.version, 0)
            self.pending, final = play_episodes(self.env, self.actor, int(seed), self.hidden_size,
                                                version)
            train_reward = float(np.mean(final["reward"]))
            train_cfe = float(np.mean(final["cfe"]))
            lags_version.append(version)
            episodes += self.env.num_envs
            steps += self.env.num_envs * self.cfg.env.episode_length
            stored = self._insert_pending()
            if not stored:
                break
        self.episodes += episodes
        self.env_steps += steps
        self.batches += 1
        return {"index": self.index, "pid": os.getpid(), "episodes": episodes, "env_steps": steps,
                "stored": stored, "versions": lags_version, "weights_version": self.actor.version,
                "epsilon": self.actor.epsilon, "train_reward": train_reward,
                "train_cfe": train_cfe, "seconds": time.monotonic() - started}


__all__ = ["RolloutActor"]
