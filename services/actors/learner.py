"""The learner actor (DESIGN §4.1): owns ``sagmcs.learning.make_learner(cfg)``; samples from all
replay shards in parallel (one call per shard, the rows split across them), ``services.sample_batches``
batches per call (one large transfer, trained on in turn), prefetches the next such chunk while it
trains, publishes weights every K updates (one ``ray.put`` per version, the ref handed to the
:class:`~services.actors.weights.WeightsStore` without waiting for its answer), and writes checkpoints in the serial trainer's format
(``sagmcs.train.checkpoint``), counters included.

The weights version is the number of updates the weights have seen, as in the serial trainer.
"""

from __future__ import annotations

import os
import sys
import time
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import ray

from sagmcs.learning.group import group_agrees, join_group
from sagmcs.learning.learner import learner_device
from sagmcs.learning.targets import given_target_values, strip_target_values
from sagmcs.replay import deal_batches, full_obs_bytes_per_step
from sagmcs.train import checkpoint as ckpt
from sagmcs.train.builder import Builder
from services.actors.faults import FaultPoint

#: Seconds a shard that failed to answer (empty, rate limited, dead) is left out of the split.
SKIP_SECONDS = 1.0
#: The most bytes of rendered observations one chunk of batches may hold (it is a transfer through
#: the object store, which ``services.run.launch`` caps at 1 GB on a local cluster).
CHUNK_BYTES = 64 * 1024 ** 2


@dataclass(frozen=True)
class LearnerTimings:
    """Where the learner's time went, totals since it started: sent with every ``train`` answer,
    carried by the driver into ``training.jsonl`` rows (as ``learner_<field>``), the metrics
    exporter and ``sagmcs bench system``."""

    wait_s: float = 0.0
    """Seconds waiting for replay batches."""
    update_s: float = 0.0
    """Seconds in gradient updates."""
    update_cpu_s: float = 0.0
    """Of those, the seconds the learner's thread ran (the rest: other threads or processes had
    its core)."""
    targets_from_shards: int = 0
    """Updates whose target values came from the replay shards."""
    targets_ahead: int = 0
    """Updates whose target values were computed during the update before: by the prefetch
    thread, or in a group by the rank while its gradients were reduced."""
    group_wait_s: float = 0.0
    """Of the update seconds, those rank 0 of a learner group waited in the gradients'
    all-reduce: for it and for slower ranks (0 for one learner)."""
    updates: int = 0
    """The updates these totals are of (the run's update counter can be ahead of them: a
    checkpoint reports the updates of a train call still in flight)."""

    def row(self) -> dict[str, float]:
        """The fields as a training row's ``learner_*`` keys."""
        return {f"learner_{k}": v for k, v in asdict(self).items()}


#: Seconds past its own time budget that rank 0 waits for the other ranks' train calls.
CALL_GRACE_S = 60.0


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("", 0))
        return s.getsockname()[1]


def batches_per_call(cfg) -> int:
    """Batches one sample call of a learner asks for: ``services.sample_batches``, fewer when
    that chunk's observations (at most ``full_obs_bytes_per_step`` per row, current and next)
    would exceed ``CHUNK_BYTES`` (one at a time for the ``paper`` preset's 200 MB batches) or its
    rows would not fit a shard (``replay.capacity / services.num_shards`` steps); at least one.
    A batch is the learner's share, ``learning.batch_size / services.num_learners`` rows."""
    B, S = rows_per_learner(cfg), cfg.services.num_shards
    batch_bytes = 2 * B * full_obs_bytes_per_step(cfg.env)
    shard_steps = max(cfg.env.episode_length, cfg.replay.capacity // S)
    return max(1, min(int(cfg.services.sample_batches), CHUNK_BYTES // batch_bytes,
                      (shard_steps - 1) * S // B))


def rows_per_learner(cfg) -> int:
    """The rows of each batch one learner of the group trains on."""
    return cfg.learning.batch_size // cfg.services.num_learners


def split(total: int, parts: int) -> list[int]:
    base, extra = divmod(int(total), int(parts))
    return [base + (1 if i < extra else 0) for i in range(parts)]


class TargetPrefetch:
    """Runs the learner's updates while a thread of its own, on ``cpus`` (cores the learner's
    own threads do not use), computes the target network's values of the batch after: the
    update then skips that forward pass. Nothing is computed ahead across a target copy, so every
    update is the one the learner would make alone."""

    def __init__(self, learner, cpus: tuple[int, ...]):
        from concurrent.futures import ThreadPoolExecutor
        self.learner = learner
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="targets",
                                       initializer=os.sched_setaffinity, initargs=(0, cpus))
        self.ahead: tuple[dict, Any] | None = None        # (batch, future of its target values)
        self.used = 0                                        # updates that got them ahead

    def update(self, batch: dict[str, Any], following: dict[str, Any] | None,
               next_q=None) -> dict[str, float]:
        """``learner.update(batch)``; ``following``: the batch after, to compute ahead (None:
        not needed); ``next_q``: the batch's target values when they came with it."""
        if self.ahead is not None:
            values = self.ahead[1].result()         # never left running beside an update
            if self.ahead[0] is batch and next_q is None:
                next_q = values
                self.used += 1
        self.ahead = None
        if following is not None and self.learner.target_kept_by_next_update():
            self.ahead = following, self.pool.submit(self.learner.target_values, following)
        return self.learner.update(batch, next_q=next_q)


@ray.remote(num_cpus=0.5, max_restarts=0)
class LearnerActor:
    def __init__(self, cfg, run_dir: str, store, shards: list, publish_every: int = 8,
                 resume: bool = False, sample_timeout: float = 0.5, version_floor: int = 0,
                 threads: int = 0, helper_cpus: tuple[int, ...] | None = None,
                 shard_targets: bool = False, gpus: float = 0, rank: int = 0,
                 group: tuple[str, int] | None = None):
        import torch
        torch.set_num_threads(threads or cfg.services.learner_threads or os.cpu_count() or 1)
        self.cfg = cfg
        # a learner group (services.num_learners > 1): rank 0, the learner the driver sees,
        # creates the other ranks (they die with it) and all join one process group before
        # their learners are built, so that rank 0's initial weights reach every rank
        self.rank, self.world = int(rank), int(cfg.services.num_learners)
        self.peers: list = []
        if self.world > 1:
            if self.rank == 0:
                group = (ray.util.get_node_ip_address(), _free_port())
                self.peers = [LearnerActor.options(num_gpus=gpus).remote(
                    cfg, run_dir, store, shards, publish_every, resume, sample_timeout,
                    version_floor, threads, gpus=gpus, rank=r, group=group)
                    for r in range(1, self.world)]
            join_group(self.rank, self.world, *group, device=learner_device(cfg.learning.device))
        self.checkpoints = Path(run_dir) / "checkpoints"
        self.store, self.shards = store, list(shards)
        self.publish_every = max(1, int(publish_every))
        self.sample_timeout = float(sample_timeout)
        ln = cfg.learning
        torch.manual_seed(ln.seed)
        self.rng = np.random.default_rng(ln.seed)
        self.learner = Builder(cfg).make_learner()
        self.counters: dict[str, int] = {}
        latest = ckpt.latest_checkpoint(run_dir) if resume else None
        if latest is not None:
            _, payload = ckpt.load_checkpoint(latest, expect=cfg)
            self.counters = ckpt.restore_training_state(payload, self.learner, self.rng)
        # a learner re-created after a crash resumes the last checkpoint's weights, but its
        # counters continue from the highest version the run has seen: weights versions (which
        # stamp episodes and policy lags) never go backwards
        self.updates = max(int(self.counters.get("updates", 0)), int(version_floor))
        self.version = -1
        self.skip_until = [0.0] * len(self.shards)
        self.next = None              # prefetched sample calls
        self.chunk = batches_per_call(cfg)
        self.ready: deque = deque()   # batches of the last chunk not trained on yet
        self.stats: dict[str, float] = {}
        self.sample_failures = 0
        self.wait_seconds = self.update_seconds = 0.0     # waiting for batches / in updates
        self.update_cpu_seconds = 0.0       # the CPU time of this thread in updates
        self.timed_updates = 0              # the updates those seconds are of
        self.fault = FaultPoint("learner")
        # (a group's ranks compute the next batch's targets while their gradients reduce)
        self.targets = TargetPrefetch(self.learner, helper_cpus) \
            if helper_cpus and cfg.services.prefetch_targets and hasattr(self.learner, "target_values") \
            and self.world == 1 else None
        self.pending = None           # (the store's set call, its version) not yet answered
        if self.rank == 0:
            self.publish()
        # the shards compute the target values of what they render (sagmcs.learning.targets);
        # not for a group, whose ranks would each send them
        self.shard_targets = bool(shard_targets) and hasattr(self.learner, "target_weights") \
            and self.world == 1
        self.sent_target: int | None = None       # the target version the shards were sent
        self.from_shards = 0                      # updates that used the shards' values
        self._send_target(wait=True)

    # ------------------------------------------------------------------ plumbing
    def pid(self) -> int:
        return os.getpid()

    def resumed_counters(self) -> dict[str, int]:
        return dict(self.counters)

    def set_shards(self, shards: list) -> None:
        for peer in self.peers:
            peer.set_shards.remote(shards)
        self.shards = list(shards)
        self.skip_until = [0.0] * len(self.shards)
        self.next = None
        self._send_target(again=True, wait=True)

    def _send_target(self, again: bool = False, wait: bool = False) -> None:
        """The target network to every shard when it changed since the last send (``again``:
        even if not, e.g. for a shard that restarted without it). One ``ray.put``; ``wait``: until
        the shards have it (else a sample call may run first: its argument is ready)."""
        if not self.shard_targets:
            return
        version = self.learner.target_version
        if version == self.sent_target and not again:
            return
        ref = ray.put(self.learner.target_weights())
        calls = [shard.set_target.remote(ref, version) for shard in self.shards]
        self.sent_target = version
        if wait:
            try:
                ray.get(calls, timeout=30)
            except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
                pass            # a shard restarting: its batches come without values meanwhile

    def publish(self) -> int:
        """The current policy weights handed to the store; returns the version the store has once
        it answers (the previous one when it is restarting: published again next time)."""
        self._offer()
        self._settle(timeout=30)
        return self.version

    def _offer(self) -> None:
        """One ``ray.put`` of the current weights and the store's ``set`` call, without waiting
        for its answer (checked at the next offer, long done by then): training goes on."""
        if self.version == self.updates or (self.pending and self.pending[1] == self.updates):
            return
        self._settle(timeout=30)
        # (a put made while the store was down is simply dropped: one put per published version)
        refs = [ray.put(self.learner.policy_weights())]
        if self.cfg.learning.policy_average > 0:        # the evaluator's, second
            refs.append(ray.put(self.learner.evaluation_weights()))
        self.pending = (self.store.set.remote(refs, self.updates, self.learner.temperature),
                        self.updates)

    def _settle(self, timeout: float) -> None:
        """Waits up to ``timeout`` s for the last offer's answer; the store then has its version."""
        if self.pending is None:
            return
        (call, version), self.pending = self.pending, None
        try:
            ray.get(call, timeout=timeout)
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
            return      # the store is restarting: publish again next time
        self.version = version

    def _issue(self, total: int, exclude=()) -> list[tuple[int, int, Any]]:
        now = time.monotonic()
        active = [i for i in range(len(self.shards))
                  if now >= self.skip_until[i] and i not in exclude]
        if not active:
            active = [i for i in range(len(self.shards)) if i not in exclude] or list(range(len(self.shards)))
        return [(i, n, self.shards[i].sample.remote(n, self.sample_timeout))
                for i, n in zip(active, split(total, len(active))) if n > 0]

    def _collect(self, calls) -> list[dict[str, Any]] | None:
        """The calls' answers (a second round on the shards that answered for the rows of those
        that did not); None when rows are missing."""
        parts, missing, good = [], 0, []
        for i, n, ref in calls:
            try:
                part = ray.get(ref, timeout=self.sample_timeout + 30.0)
            except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
                part = None
            if part is None:
                missing += n
                self.skip_until[i] = time.monotonic() + SKIP_SECONDS
            else:
                parts.append(part)
                good.append(i)
        if missing and good:      # a second round on the shards that answered
            bad = [i for i in range(len(self.shards)) if i not in good]
            for i, n, ref in self._issue(missing, exclude=bad):
                try:
                    part = ray.get(ref, timeout=self.sample_timeout + 30.0)
                except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
                    part = None
                if part is None:
                    self.skip_until[i] = time.monotonic() + SKIP_SECONDS
                else:
                    parts.append(part)
                    missing -= n
        if missing:
            self.sample_failures += 1
            return None
        if self.shard_targets and not all("target_q" in p for p in parts):
            parts = [strip_target_values(p) for p in parts]     # a shard without the target:
            self._send_target(again=True)                        # restarted, send it again
        return parts

    def _next_batch(self, batch_size: int) -> dict[str, Any] | None:
        """The next batch of the current chunk. At its last batch the prefetched chunk is
        collected, so that the batch after is at hand (for :class:`TargetPrefetch` and a group's
        targets computed ahead; not with chunks of one batch, ``paper``'s), and the calls for
        the one after that are issued at once: they render while the chunk trains. None when
        nothing is left and the shards could not serve a whole chunk in time."""
        if len(self.ready) <= 1:
            rows = batch_size * self.chunk
            calls = self.next if self.next is not None else self._issue(rows)
            self.next = None
            waited = time.monotonic()
            answers = self._collect(calls)
            self.next = self._issue(rows)
            self.wait_seconds += time.monotonic() - waited
            if answers is not None:
                self.ready.extend(deal_batches(answers, self.chunk))
        return self.ready.popleft() if self.ready else None

    # ------------------------------------------------------------------ training
    def train(self, max_updates: int, max_seconds: float = 2.0,
              progress: float | None = None) -> dict[str, Any]:
        """Up to ``max_updates`` updates (fewer when the shards make it wait, or after
        ``max_seconds``), at the learning rate of ``progress`` (the share of training done).
        The next batch's sample calls are issued before each update runs."""
        started = time.monotonic()
        self.fault.tick()
        peers = [p.train.remote(max_updates, max_seconds, progress) for p in self.peers]
        try:
            out = self._train(started, max_updates, max_seconds, progress)
            out["rank_pids"] = [r["pid"] for r in ray.get(peers, timeout=max_seconds + CALL_GRACE_S)]
        except (RuntimeError, ray.exceptions.RayError) as exc:
            if self.world == 1:
                raise
            # a rank died (its collective failed): this rank goes too, the driver re-creates
            # the group from the last checkpoint
            print(f"learner rank {self.rank}: the group broke ({type(exc).__name__}: "
                  f"{str(exc).splitlines()[0] if str(exc) else ''}); exiting", file=sys.stderr)
            os._exit(1)
        return out

    def _train(self, started: float, max_updates: int, max_seconds: float,
               progress: float | None) -> dict[str, Any]:
        if progress is not None:
            self.learner.set_progress(progress)
        rows = rows_per_learner(self.cfg)                       # this rank's share of a batch
        done, lags = 0, []
        agreed = False       # a group's last update carried every rank's vote for this one
        while True:
            if done >= max_updates and not agreed:
                break             # the same on every rank: no agreement needed to stop
            going = time.monotonic() - started < max_seconds
            batch = self._next_batch(rows) if going or agreed else None
            if not agreed and not group_agrees(batch is not None):   # every rank, or none
                if batch is not None:
                    self.ready.appendleft(batch)
                break
            computed, cpu = time.monotonic(), time.thread_time()
            given = self._given(batch)
            self.from_shards += given is not None
            if self.targets is not None:
                following = self.ready[0] if self.ready else None
                if following is not None and self._given(following) is not None \
                        and self.learner.target_kept_by_next_update():
                    following = None             # its values come with it: nothing to compute
                self.stats = self.targets.update(batch, following, next_q=given)
            elif self.world > 1:
                # the next batch's targets while the gradients reduce; giving it votes for the
                # next update in the same all-reduce (no group_agrees before it)
                more = done + 1 < max_updates and time.monotonic() - started < max_seconds
                following = self.ready[0] if self.ready and more else None
                self.stats = self.learner.update(batch, ahead=following)
                agreed = self.learner.group_goes_on
            else:
                self.stats = self.learner.update(batch, next_q=given)
            self.update_seconds += time.monotonic() - computed
            self.update_cpu_seconds += time.thread_time() - cpu
            self.timed_updates += 1
            self._send_target()
            self.updates += 1
            done += 1
            if len(lags) < 256:
                lags.extend((self.version - np.asarray(batch["weights_version"])).clip(0)[:8].tolist())
            if self.rank == 0 and self.updates % self.publish_every == 0:
                self._offer()
        if self.pending is not None and ray.wait([self.pending[0]], timeout=0)[0]:
            self._settle(timeout=0)
        return {"pid": os.getpid(), "done": done, "updates": self.updates,
                "weights_version": self.version, "stats": dict(self.stats),
                "alpha": self.learner.temperature, "policy_lag": lags,
                "sample_failures": self.sample_failures, "seconds": time.monotonic() - started,
                "timings": LearnerTimings(
                    self.wait_seconds, self.update_seconds, self.update_cpu_seconds,
                    self.from_shards, self.targets.used if self.targets is not None
                    else getattr(self.learner, "ahead_used", 0),
                    self.learner.group_wait_s, self.timed_updates)}

    def _given(self, batch: dict[str, Any]):
        """The batch's target values from the shards, if of the learner's current target."""
        if not self.shard_targets:
            return None
        return given_target_values(batch, self.learner.target_version)

    def checkpoint(self, counters: dict[str, int], name: str = "latest.pt") -> dict[str, int]:
        """Writes ``checkpoints/<name>``; returns the counters written (the learner's own updates
        and weights version with the driver's episodes, env steps and evaluations)."""
        self._settle(timeout=30)
        counters = {**counters, "updates": self.updates, "weights_version": self.version}
        ckpt.save_training_state(self.checkpoints / name, self.cfg, self.learner, counters,
                                 self.rng,
                                 replay=self._shard_states() if name == "latest.pt" else None)
        return counters

    def _shard_states(self) -> dict[str, Any] | None:
        """Every shard's contents (``learning.checkpoint_replay``), or None when a shard does not
        answer (being restarted): the checkpoint is then written without the replay."""
        if not self.cfg.learning.checkpoint_replay:
            return None
        try:
            return {"shards": ray.get([s.state.remote() for s in self.shards], timeout=120)}
        except (ray.exceptions.RayError, ray.exceptions.GetTimeoutError) as exc:
            print(f"learner: checkpoint without the replay ({type(exc).__name__})", file=sys.stderr)
            return None


__all__ = ["LearnerActor", "LearnerTimings", "batches_per_call", "rows_per_learner", "split"]
