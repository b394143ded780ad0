"""The driver of a distributed run: the serial trainer's loop (:class:`sagmcs.train.loop.TrainingLoop`)
with its parts behind Ray actors. It keeps rollouts, learner calls, shard polls and evaluations in
flight, handles each kind of result as it arrives, supervises the components (DESIGN §4.5) and
finishes like the serial trainer: final publish, checkpoint, evaluation and table.

    driver = Driver(cfg, run, service, loop, updates_per_call=10)
    result = driver.run()
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import ray

from sagmcs.seeds import episode_seed
from sagmcs.train.loop import TrainingLoop, TrainResult
from services.actors.learner import LearnerTimings
from services.run.supervision import (ACTOR_ERRORS, Component, TaskFailed, stop_after_failure)

#: Seconds between replay-shard size polls.
STATS_EVERY_S = 1.0
#: Seconds a driver waits on a control call (publish, checkpoint, save_policy).
CALL_TIMEOUT_S = 120


@dataclass
class DistributedResult(TrainResult):
    restarts: dict[str, int] = field(default_factory=dict)
    components: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class Service:
    """The components of one run and the weights store they share."""

    store: Any
    shards: list[Component]
    learner: Component
    actors: list[Component]
    evaluator: Component
    version_floor: list[int] = field(default_factory=lambda: [0])
    """[the highest weights version seen]: what a re-created learner continues from."""

    def components(self) -> list[Component]:
        return [self.learner, *self.shards, *self.actors, self.evaluator]

    def rows(self) -> list[dict[str, Any]]:
        """Every component's row, a learner group's other ranks after the learner's."""
        return [row for c in self.components() for row in c.rows()]

    def restarts(self) -> dict[str, int]:
        out = {"rollout": sum(a.restarts for a in self.actors),
               "shard": sum(s.restarts for s in self.shards),
               "learner": self.learner.restarts, "evaluator": self.evaluator.restarts}
        out["total"] = sum(out.values())
        return out


class Driver:
    """One handler per kind of result (rollout, train, stats, eval) and a ``finish()``."""

    def __init__(self, cfg, run, service: Service, loop: TrainingLoop, updates_per_call: int,
                 exporter=None, on_progress_extra=None):
        self.cfg, self.rundir, self.service, self.loop = cfg, run, service, loop
        self.counters = loop.counters
        self.updates_per_call = int(updates_per_call)
        self.exporter = exporter
        self.extra = on_progress_extra or (lambda: {})
        self.inflight: dict[Any, tuple[str, Component]] = {}
        self.next_batch = self.counters.episodes // cfg.services.envs_per_actor
        self.replay_size: dict[str, int] = {}
        self.lags: list[float] = []
        self.learner_time = LearnerTimings()
        self.last_stats = -float("inf")      # the first round of size polls goes out at once
        self.runs_handled = 0                 # rollout results handled so far
        self.train_after_runs = 0             # ... when the train call in flight was submitted

    # ------------------------------------------------------------------ submitting work
    def _submit(self, kind: str, comp: Component, ref) -> None:
        self.inflight[ref] = (kind, comp)

    def _pending(self, kind: str) -> int:
        return sum(1 for k, _ in self.inflight.values() if k == kind)

    def _acting_done(self) -> bool:
        return self.loop.acting_done(self._pending("run") * self.cfg.services.envs_per_actor)

    def _submit_run(self, actor: Component) -> None:
        shards = self.service.shards
        shard = shards[self.service.actors.index(actor) % len(shards)].handle   # client-side routing
        seed = episode_seed(self.cfg.learning.seed, self.next_batch)
        self.next_batch += 1
        self._submit("run", actor, actor.handle.run.remote([seed], self.loop.progress(),
                                                           self.service.store, shard))

    def _submit_train(self) -> None:
        learner = self.service.learner
        self.train_after_runs = self.runs_handled
        self._submit("train", learner, learner.handle.train.remote(self.updates_per_call,
                                                                  progress=self.loop.progress()))

    # ------------------------------------------------------------------ the loop
    def run(self) -> DistributedResult:
        for actor in self.service.actors:
            if not self._acting_done():
                self._submit_run(actor)
        if self.inflight:
            self._submit_train()
        interrupted = False
        try:
            while self.inflight:
                ready, _ = ray.wait(list(self.inflight), num_returns=1, timeout=0.5)
                for ref in ready:
                    self._handle(ref)
                self._schedule()
        except KeyboardInterrupt:
            interrupted = True
        except TaskFailed as failed:
            stop_after_failure(failed, self.service.learner, self.counters, self.save)
        return self.finish(interrupted)

    def _handle(self, ref) -> None:
        kind, comp = self.inflight.pop(ref)
        try:
            out = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            raise TaskFailed(comp, exc) from exc
        except ACTOR_ERRORS as exc:
            self.on_actor_error(kind, comp, exc)
            return
        comp.seen(out["pid"] if out else None)
        getattr(self, f"on_{kind}")(comp, out)

    def on_actor_error(self, kind: str, comp: Component, exc: BaseException) -> None:
        recreated = comp.failed(exc)
        if kind == "run" and not self._acting_done():
            self._submit_run(comp)
        elif kind == "train":               # a re-created learner was made with the shards
            self._submit_train()
        elif kind == "stats":
            # its size is unknown until it answers again (a restarted shard comes back empty)
            self.replay_size.pop(str(self.service.shards.index(comp)), None)
            if recreated:                       # the learner needs the new shard
                self.service.learner.handle.set_shards.remote(
                    [s.handle for s in self.service.shards])

    # ------------------------------------------------------------------ one handler per result
    def on_run(self, actor: Component, out: dict[str, Any]) -> None:
        final = None
        if out["train_reward"] is not None:
            final = {"reward": [out["train_reward"]], "cfe": [out["train_cfe"]]}
        self.loop.acted(out["episodes"], out["env_steps"], final, out["epsilon"])
        self.runs_handled += 1
        if not self._acting_done():
            self._submit_run(actor)
        if out["episodes"]:
            self._record(out["index"])

    def _record(self, actor_index: int | None, final: bool = False) -> None:
        """One training row (and the metrics it feeds); ``final``: the row written at the end,
        after the learner's last updates (its progress report says so)."""
        def export(row: dict[str, Any]) -> None:
            if self.exporter is not None:
                self.exporter.update_from_training({**row, "episodes": self.counters.episodes,
                                                    "actor_restarts": row["restarts"]["total"]})

        self.loop.record_training(
            {"policy_lag": list(self.lags), **self.extra(), "final": final,
             "components": self.service.rows()},
            before_report=export, actor=actor_index, replay_size=dict(self.replay_size),
            policy_lag_mean=sum(self.lags) / len(self.lags) if self.lags else None,
            restarts=self.service.restarts(), **self.learner_time.row())

    def on_train(self, learner: Component, out: dict[str, Any]) -> None:
        learner.rank_pids = list(out.get("rank_pids", []))
        self.loop.learned(out["updates"], max(out["weights_version"], 0), out["stats"], out["alpha"])
        self.service.version_floor[0] = self.counters.weights_version
        self.lags = (self.lags + list(out["policy_lag"]))[-256:]
        self.learner_time = out["timings"]
        if self.exporter is not None:
            self.exporter.update_from_training({
                "updates": self.counters.updates, "policy_lag": out["policy_lag"],
                **self.learner_time.row(), "weights_version": self.counters.weights_version,
                "alpha": self.loop.alpha, **self.loop.stats})
        # after the last rollout the learner drains what the replay ratio still allows, as the
        # serial trainer does after its last batch: until a call that saw every insert (one
        # submitted after the last rollout result) finds nothing left to sample
        if self._pending("run") or out["done"] > 0 or self.train_after_runs < self.runs_handled:
            self._submit_train()

    def on_stats(self, shard: Component, out: dict[str, Any]) -> None:
        self.replay_size[str(out["index"])] = out["size"]

    def on_eval(self, evaluator: Component, out: dict[str, Any] | None) -> None:
        if out is None:
            return
        record = self.loop.record_evaluation(out["summary"], out["weights_version"], self.save_policy)
        if self.exporter is not None:
            self.exporter.update_from_evaluation(record)

    # ------------------------------------------------------------------ scheduled work
    def _schedule(self) -> None:
        busy = {(k, id(c)) for k, c in self.inflight.values()}
        evaluator = self.service.evaluator
        if ("eval", id(evaluator)) not in busy and self.loop.take_evaluation():
            self._submit("eval", evaluator, self._evaluate_call())
        if time.monotonic() - self.last_stats > STATS_EVERY_S:
            for s in self.service.shards:
                if ("stats", id(s)) not in busy:
                    self._submit("stats", s, s.handle.stats.remote())
            self.last_stats = -float("inf")      # the first round of size polls goes out at once
        self.runs_handled = 0                 # rollout results handled so far
        self.train_after_runs = 0             # ... when the train call in flight was submitted
        if self.loop.checkpoint_due():
            self.loop.checkpointed()
            self._periodic_save()
        if not self._pending("run") and not self._pending("train"):
            # acting is over and the learner has nothing left to wait for: drop the stats polls
            for ref, (k, _) in list(self.inflight.items()):
                if k == "stats":
                    self.inflight.pop(ref)

    def _evaluate_call(self):
        return self.service.evaluator.handle.evaluate.remote(
            self.service.store, self.cfg.eval.episodes, self.cfg.eval.seed)

    def _periodic_save(self) -> None:
        try:
            self.save()
        except ray.exceptions.RayTaskError as exc:
            raise TaskFailed(self.service.learner, exc) from exc
        except ACTOR_ERRORS:
            pass          # the learner died: its pending train call reports and restarts it

    # ------------------------------------------------------------------ saving
    def save(self, name: str = "latest.pt") -> None:
        counters = {k: v for k, v in vars(self.counters).items()
                    if k not in ("updates", "weights_version")}
        written = ray.get(self.service.learner.handle.checkpoint.remote(counters, name),
                          timeout=CALL_TIMEOUT_S)
        self.counters.updates = max(self.counters.updates, written["updates"])
        self.counters.weights_version = max(self.counters.weights_version,
                                            written["weights_version"])

    def save_policy(self, record: dict[str, Any], name: str) -> bool:
        """checkpoints/``name`` (best.pt …): exactly the weights this evaluation saw, as a
        weights-only policy; False when the evaluator died or was re-created meanwhile (the
        next evaluation tries best.pt again)."""
        card = {"counters": dict(vars(self.counters)), "evaluation": record}
        try:
            ray.get(self.service.evaluator.handle.save_policy.remote(
                str(self.rundir.checkpoints / name), card), timeout=CALL_TIMEOUT_S)
        except (*ACTOR_ERRORS, ray.exceptions.RayTaskError, ray.exceptions.GetTimeoutError):
            return False
        return True

    # ------------------------------------------------------------------ the end
    def finish(self, interrupted: bool) -> DistributedResult:
        """Final publish and checkpoint, then (unless interrupted) the final evaluation, counted
        in a last checkpoint. A learner or evaluator that dies here is re-created once."""
        learner = self.service.learner
        for _ in range(2):
            try:
                self.counters.weights_version = ray.get(learner.handle.publish.remote(),
                                                        timeout=CALL_TIMEOUT_S)
                self.save()
                break
            except ACTOR_ERRORS as exc:
                if not learner.failed(exc):      # the learner has no Ray restarts: a new one
                    learner.recreate()
        try:
            self._record(None, final=True)   # the learner's final counters and statistics
        except KeyboardInterrupt:
            interrupted = True  # a stop request while finishing: the checkpoint is written
        if not interrupted and self.loop.needs_final_evaluation():
            self._final_evaluation()
            try:
                self.save()             # again, with the final evaluation counted
            except ACTOR_ERRORS:
                pass                    # the learner died after the checkpoint above: it stays
        base = self.loop.result(interrupted)
        return DistributedResult(**vars(base), restarts=self.service.restarts(),
                                 components=self.service.rows())

    def _final_evaluation(self) -> None:
        for _ in range(2):
            try:
                out = ray.get(self._evaluate_call())
            except ACTOR_ERRORS as exc:
                self.service.evaluator.failed(exc)
                continue
            self.on_eval(self.service.evaluator, out)
            return


__all__ = ["Driver", "DistributedResult", "Service"]
