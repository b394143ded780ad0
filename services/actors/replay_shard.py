"""A replay shard: :class:`sagmcs.replay.CompactReplay` behind a Ray actor, with a Reverb-style
rate limiter (:class:`sagmcs.replay.RateLimiter`, DESIGN §4.1) that inserts and samples wait on:

- every wait is bounded by a timeout: the call then returns ``None`` (sample) or ``False`` (insert)
  and the caller retries later, so nothing deadlocks on a small machine.
- once the learner has sent its target network (``set_target``, at each target copy), every
  sampled batch also carries that network's values of its next observations
  (:class:`sagmcs.learning.targets.TargetNetwork`), computed here instead of in the learner.

The actor is an asyncio actor: a waiting insert never blocks a sample (or ``stats()``) and vice
versa. Sampling itself (rendering observations) runs in the event loop, one call at a time.
"""

from __future__ import annotations

import asyncio
import os
import sys
import time
from typing import Any

import numpy as np
import ray

from sagmcs.replay import CompactReplay, RateLimiter
from services.actors.faults import FaultPoint

#: The shard process's GIL switch interval (Python's default: 5 ms).
GIL_SWITCH_S = 0.0002


def shard_capacity(cfg, num_shards: int, hidden_size: int) -> int:
    """Env steps one shard holds: ``replay.capacity / S``, lowered so that the shard's arrays fit
    ``replay.max_bytes / S``."""
    T = cfg.env.episode_length
    steps = max(T, cfg.replay.capacity // num_shards)
    budget = cfg.replay.max_bytes / num_shards
    # np.empty arrays: probing a size touches nothing. The slot pool makes bytes a little more
    # than linear in steps, so a proportional cut can overshoot: cut again until it fits.
    while steps > T and (nbytes := CompactReplay(cfg.env, steps, hidden_size).nbytes()) > budget:
        steps = max(T, int(steps * budget / nbytes) - 1)
    return int(steps)


@ray.remote(num_cpus=0.1, max_restarts=3, max_task_retries=0)
class ReplayShard:
    """One shard. ``insert(episodes)`` → True, or False when it timed out waiting for the
    learner; ``sample(n)`` → a rendered batch (see ``CompactReplay.sample``) or None when it timed
    out waiting for inserts; ``stats()`` → size, inserts, samples, pid, …"""

    def __init__(self, cfg, index: int, capacity_steps: int, hidden_size: int, min_size: int,
                 samples_per_insert: float, error_buffer: float, seed: int = 0):
        import torch
        torch.set_num_threads(1)
        # the torch thread's forward passes are many ops, each taking the GIL back from the event
        # loop's Python (rendering, inserts): hand it over sooner than every 5 ms
        sys.setswitchinterval(GIL_SWITCH_S)
        self.index = int(index)
        self.cfg = cfg
        self.replay = CompactReplay(cfg.env, capacity_steps, hidden_size,
                                    seed=int(np.random.SeedSequence([seed, index, 7]).generate_state(1)[0]))
        self.limiter = RateLimiter(min(min_size, capacity_steps), samples_per_insert, error_buffer)
        self.cond = None                # created lazily inside the actor's event loop
        self.inserts = self.samples = self.insert_timeouts = self.sample_timeouts = 0
        self.episodes = 0
        self.started = time.time()
        self.fault = FaultPoint("shard")
        self.targets = None             # a TargetNetwork once the learner has sent one
        self.torch_thread = None        # the one thread that loads it and computes with it

    def _condition(self) -> asyncio.Condition:
        if self.cond is None:
            self.cond = asyncio.Condition()
        return self.cond

    async def _wait(self, predicate, timeout: float) -> bool:
        cond = self._condition()
        try:
            await asyncio.wait_for(cond.wait_for(predicate), timeout=max(0.0, timeout))
            return True
        except asyncio.TimeoutError:
            return False

    async def insert(self, episodes: list, timeout: float = 5.0) -> bool:
        cond = self._condition()
        async with cond:
            if not await self._wait(self.limiter.can_insert, timeout):
                self.insert_timeouts += 1
                return False
            for episode in episodes:
                self.replay.add(episode)
                self.limiter.inserted += int(episode.num_steps)
            self.inserts += 1
            self.episodes += len(episodes)
            cond.notify_all()
        return True

    async def sample(self, batch_size: int, timeout: float = 1.0) -> dict[str, Any] | None:
        cond = self._condition()
        async with cond:
            ok = await self._wait(lambda: self.limiter.can_sample(len(self.replay), batch_size),
                                  timeout)
            if not ok:
                self.sample_timeouts += 1
                return None
            ln = self.cfg.learning
            batch = self.replay.sample(int(batch_size), n_step=ln.n_step, gamma=ln.gamma)
            self.limiter.sampled += int(batch_size)
            self.samples += 1
            cond.notify_all()
        if self.targets is None:
            return batch
        # on the shard's one torch thread, off the event loop (inserts and stats go on meanwhile)
        # and in call order with the loads, so a batch's version is the weights it was computed with
        return await asyncio.get_running_loop().run_in_executor(
            self.torch_thread, self.targets.annotate, batch)

    async def set_target(self, weights: dict, version: int) -> None:
        """The learner's target network (weights and version) for the batches sampled next."""
        if self.targets is None:
            from concurrent.futures import ThreadPoolExecutor

            import torch

            from sagmcs.learning.allocator import keep_freed_memory
            from sagmcs.learning.targets import TargetNetwork
            keep_freed_memory()         # a forward pass a call: keep its blocks, as the learner does
            self.targets = TargetNetwork(self.cfg)
            self.torch_thread = ThreadPoolExecutor(1, thread_name_prefix="targets",
                                                   initializer=torch.set_num_threads, initargs=(1,))
        await asyncio.get_running_loop().run_in_executor(
            self.torch_thread, self.targets.load, weights, version)

    async def stats(self) -> dict[str, Any]:
        if len(self.replay):             # shard:N counts the polls once the actors' data is in
            self.fault.tick()
        return {"index": self.index, "pid": os.getpid(), "size": len(self.replay),
                "episodes": self.replay.num_episodes, "inserts": self.inserts,
                "samples": self.samples, "inserted_steps": self.limiter.inserted,
                "sampled_transitions": self.limiter.sampled, "insert_timeouts": self.insert_timeouts,
                "sample_timeouts": self.sample_timeouts, "nbytes": self.replay.nbytes(),
                "started": self.started}

    async def pid(self) -> int:
        return os.getpid()

    async def state(self) -> dict[str, Any]:
        """The shard's contents and replay-ratio counts, for the learner's checkpoint."""
        async with self._condition():
            return {"replay": self.replay.state_dict(), "limiter": self.limiter.state_dict(),
                    "episodes": self.episodes}

    async def restore(self, state: dict[str, Any]) -> int:
        """Loads a :meth:`state` (a resumed run's, before any insert); returns the size."""
        cond = self._condition()
        async with cond:
            self.replay.load_state_dict(state["replay"])
            self.limiter.load_state_dict(state["limiter"])
            self.episodes = int(state["episodes"])
            cond.notify_all()
        return len(self.replay)


__all__ = ["ReplayShard", "shard_capacity"]
