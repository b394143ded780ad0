"""The driver of distributed training (DESIGN §4.1, §4.5): starts a local Ray cluster (loopback,
capped object store) or joins one, builds replay shards, the weights store, the learner, the
rollout actors and the evaluator from one config, drives the loop, supervises (restarts what dies,
counts restarts), evaluates every ``eval.interval_updates`` updates, writes the run directory like
the serial trainer and a final checkpoint on exit and on Ctrl-C.

    result = train_distributed(load_config("tiny"), "runs/tiny", num_actors=2, num_shards=2)

Only loops and data movement live here; the maths is ``sagmcs``'s.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import ray

from sagmcs.config import Config
from sagmcs.env.metrics import DIAGNOSTIC_NAMES, METRIC_NAMES
from sagmcs.seeds import episode_seed
from sagmcs.train.rundir import RunDir
from sagmcs.train.serial import Counters, TrainResult, with_episodes
from services.supervision import (ACTOR_ERRORS, Component, TaskFailed, TrainingFailed,
                                  stop_after_failure)

#: Object store cap of a local cluster (DESIGN §4.6).
OBJECT_STORE_BYTES = 1_000_000_000


@dataclass
class DistributedResult(TrainResult):
    restarts: dict[str, int] = field(default_factory=dict)
    components: list[dict[str, Any]] = field(default_factory=list)


def start_ray(address: str | None = None, num_cpus: int | None = None) -> bool:
    """Joins ``address`` or starts a local cluster sized to the machine; returns True when this
    call started Ray (the caller then shuts it down). Reuses an already initialised Ray."""
    if ray.is_initialized():
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    # Ctrl-C in a terminal reaches the whole process group: the local GCS and raylet are started
    # with SIGINT ignored (inherited), so only the driver sees it and can write the final
    # checkpoint before shutting the cluster down.
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGINT) if main_thread else None
    # ray.init replaces the driver's SIGTERM handler by sys.exit; the caller's one (the CLI's
    # stop-like-Ctrl-C handler) is put back so that SIGTERM also ends in a final checkpoint
    previous_term = signal.getsignal(signal.SIGTERM) if main_thread else None
    if main_thread:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        if address is not None:
            ray.init(address=address, log_to_driver=False)
        else:
            # address="local": a new cluster even when `ray start` left one running here
            ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 2,
                     object_store_memory=OBJECT_STORE_BYTES, include_dashboard=False,
                     _node_ip_address="127.0.0.1", log_to_driver=False)
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous)
            if previous_term is not None:
                signal.signal(signal.SIGTERM, previous_term)
    return True


def train_distributed(cfg: Config, run_dir: str | Path, num_actors: int | None = None,
                      num_shards: int | None = None, episodes: int | None = None,
                      duration: float | None = None, address: str | None = None,
                      resume: bool = False,
                      on_progress: Callable[[dict[str, Any]], None] | None = None,
                      checkpoint_every_s: float = 120.0, publish_every: int | None = None,
                      updates_per_call: int | None = None, metrics_port: int | None = None,
                      metrics_host: str | None = None,
                      grpc_port: int | None = None, grpc_token: str | None = None,
                      grpc_tls=None) -> DistributedResult:
    """Trains until ``episodes`` (default ``learning.episodes``) are played or for ``duration``
    seconds. ``metrics_port`` (0: a free port) serves Prometheus metrics from the driver on
    ``metrics_host`` (default ``services.bind_host``) while training runs; the row passed to
    ``on_progress`` then carries ``metrics_port``. ``grpc_port`` (0: a free port) serves the
    ``sagmcs.v1.Evaluator`` API from the driver over the live run directory, with every
    component's state, pid and restarts in the status; ``grpc_token`` (a bearer token) and
    ``grpc_tls`` (a :class:`services.grpc_server.TlsConfig`) protect it."""
    from services.evaluator import EvaluatorActor
    from services.learner import LearnerActor
    from services.replay_shard import ReplayShard, shard_capacity
    from services.rollout import RolloutActor, WeightsStore

    cfg = with_episodes(cfg, episodes)
    ln, E, T = cfg.learning, cfg.services.envs_per_actor, cfg.env.episode_length
    N = int(num_actors or cfg.services.num_actors)
    S = int(num_shards or cfg.services.num_shards)
    if N < 1 or S < 1:
        raise ValueError(f"num_actors and num_shards must be >= 1, got {N} and {S}")
    if ln.demo_fraction > 0:
        raise ValueError("learning.demo_fraction: demonstrations are a serial-trainer option for "
                         "now; train with --serial or set it to 0")
    if duration is not None and not 0 < duration < float("inf"):     # nan fails both
        raise ValueError(f"duration: expected seconds > 0, got {duration}")
    for name, value in (("metrics_port", metrics_port), ("grpc_port", grpc_port)):
        if value is not None and not 0 <= value <= 65535:
            raise ValueError(f"{name}: expected a port in [0, 65535], got {value}")
    run = RunDir(run_dir)
    run.prepare(cfg, resume=resume)
    started_ray = driving = False
    try:
        if resume:      # a checkpoint that does not load: one line here, not a failed learner
            from sagmcs.train.checkpoint import load_checkpoint
            load_checkpoint(run.latest_checkpoint(), expect=cfg)
        started_ray = start_ray(address)
        from sagmcs.models import build_model
        hidden = getattr(build_model(cfg.model, cfg.env), "hidden_size", 0)
        capacity = shard_capacity(cfg, S, hidden)
        spi = cfg.replay.samples_per_insert
        min_size = max(-(-cfg.replay.min_size // S), ln.batch_size // S + 1)
        error_buffer = spi * max(E * T, ln.batch_size) * 2.0

        store = WeightsStore.remote()
        shards = [Component(f"shard-{i}", lambda i=i: ReplayShard.remote(
            cfg, i, capacity, hidden, min_size, spi, error_buffer, seed=ln.seed)) for i in range(S)]
        learner = Component("learner", lambda: LearnerActor.remote(
            cfg, str(run.path), store, [s.handle for s in shards],
            publish_every or max(1, round(cfg.updates_per_episode)),
            resume or run.latest_checkpoint() is not None))    # a re-created learner resumes
        actors = [Component(f"rollout-{i}", lambda i=i: RolloutActor.remote(cfg, i))
                  for i in range(N)]
        evaluator = Component("evaluator", lambda: EvaluatorActor.remote(cfg))
        components = [learner, *shards, *actors, evaluator]
        for c, pid in zip(components, ray.get([c.handle.pid.remote() for c in components])):
            c.seen(pid)
        exporter = None
        if metrics_port is not None:
            from services.metrics import MetricsExporter
            exporter = MetricsExporter()
            host = metrics_host or cfg.services.bind_host
            try:
                exporter.port = exporter.start_http(host, metrics_port)
            except OSError as exc:
                raise OSError(f"metrics: cannot bind {host}:{metrics_port} "
                              f"({exc.strerror or exc})") from None
        server = None
        if grpc_port is not None:
            from services.grpc_server import serve
            from services.run_source import RunDirSource
            source = RunDirSource(run.path, components=lambda: [
                {"name": c.name, "state": c.state, "pid": c.pid or 0, "restarts": c.restarts}
                for c in components])
            server, port = serve(source, host=metrics_host or cfg.services.bind_host, port=grpc_port,
                                 token=grpc_token, tls=grpc_tls)
            print(f"gRPC API on {metrics_host or cfg.services.bind_host}:{port}", file=sys.stderr)
            if on_progress is not None:
                report = on_progress
                on_progress = lambda row: report({**row, "grpc_port": port})  # noqa: E731
        try:
            driving = True
            return _drive(cfg, run, duration, resume, on_progress, checkpoint_every_s,
                          updates_per_call or max(1, round(cfg.updates_per_episode)),
                          store, shards, learner, actors, evaluator, exporter)
        finally:
            if exporter is not None:
                exporter.stop_http()
            if server is not None:
                server.stop(1.0)
    except BaseException:
        if not (resume or driving):
            run.discard()     # a new run that failed to start: the same command can run again
        raise
    finally:
        if started_ray:
            ray.shutdown()


def _drive(cfg, run, duration, resume, on_progress, checkpoint_every_s, updates_per_call,
           store, shards, learner, actors, evaluator, exporter=None) -> DistributedResult:
    ln, E = cfg.learning, cfg.services.envs_per_actor
    counters = Counters()
    if resume:
        stored = ray.get(learner.handle.resumed_counters.remote())
        if stored:
            counters = Counters(**{k: int(stored.get(k, 0)) for k in vars(counters)})
    history = run.read_evaluations()
    counters.evaluations = len(history) if resume else 0
    target = ln.episodes
    started = last_save = last_stats = time.monotonic()
    checkpointed = run.latest_checkpoint() is not None
    deadline = None if duration is None else started + duration
    steps0, updates0 = counters.env_steps, counters.updates
    next_batch = counters.episodes // E
    interval = cfg.eval.interval_updates
    next_eval = (counters.updates // interval + 1) * interval
    inflight: dict[Any, tuple[str, Any, int]] = {}   # ref → (kind, component, episodes)
    stats: dict[str, float] = {}
    alpha = float(ln.alpha_init)
    replay_size: dict[str, int] = {}
    train_reward = train_cfe = epsilon = None
    lags: list[float] = []
    learner_time = {"learner_wait_s": 0.0, "learner_update_s": 0.0}
    interrupted = False

    def restarts() -> dict[str, int]:
        out = {"rollout": 0, "shard": 0, "learner": learner.restarts, "evaluator": evaluator.restarts}
        out["rollout"] = sum(a.restarts for a in actors)
        out["shard"] = sum(s.restarts for s in shards)
        out["total"] = out["rollout"] + out["shard"] + out["learner"] + out["evaluator"]
        return out

    def acting_done() -> bool:
        if deadline is not None:
            return time.monotonic() >= deadline
        return counters.episodes + E * sum(1 for k, _, _ in inflight.values() if k == "run") >= target

    def progress() -> float:
        if deadline is not None:
            return min(1.0, (time.monotonic() - started) / duration)
        return min(1.0, counters.episodes / target)

    def submit_run(actor: Component) -> None:
        nonlocal next_batch
        shard = shards[actors.index(actor) % len(shards)].handle    # client-side routing
        ref = actor.handle.run.remote([episode_seed(ln.seed, next_batch)], progress(), store, shard)
        next_batch += 1
        inflight[ref] = ("run", actor, E)

    def submit(kind: str, c: Component, ref) -> None:
        inflight[ref] = (kind, c, 0)

    def evaluation_record(result: dict[str, Any]) -> dict[str, Any]:
        version = int(result["weights_version"])
        record = {"step": counters.env_steps, "episode": counters.episodes, "updates": version,
                  "weights_version": version, "time": time.time(), **result["summary"]}
        counters.evaluations += 1
        run.append_evaluation(record)
        history.append(record)
        if record["cfe"]["mean"] >= max(h["cfe"]["mean"] for h in history):
            try:   # best.pt: exactly the weights this evaluation saw, as a weights-only policy
                ray.get(evaluator.handle.save_policy.remote(
                    str(run.checkpoints / "best.pt"), {"counters": dict(vars(counters)),
                                                       "evaluation": record}), timeout=120)
            except (*ACTOR_ERRORS, ray.exceptions.RayTaskError):
                pass      # the evaluator died or was re-created: the next best one writes it
        return record

    def save(name: str = "latest.pt") -> None:
        written = ray.get(learner.handle.checkpoint.remote(
            {k: v for k, v in vars(counters).items() if k not in ("updates", "weights_version")},
            name), timeout=120)
        counters.updates, counters.weights_version = written["updates"], written["weights_version"]

    for a in actors:
        if not acting_done():
            submit_run(a)
    if inflight:
        submit("train", learner, learner.handle.train.remote(updates_per_call))
    try:
        while inflight:
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=0.5)
            latest_eval = None
            for ref in ready:
                kind, comp, _ = inflight.pop(ref)
                try:
                    out = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    raise TaskFailed(comp, exc) from exc
                except ACTOR_ERRORS as exc:
                    recreated = comp.failed(exc)
                    if kind == "run" and not acting_done():
                        submit_run(comp)
                    elif kind == "train":      # a re-created learner was made with the shards
                        submit("train", comp, comp.handle.train.remote(updates_per_call))
                    elif kind == "stats" and recreated:     # the learner needs the new shard
                        learner.handle.set_shards.remote([s.handle for s in shards])
                    continue
                if kind == "run":
                    comp.seen(out["pid"])
                    counters.episodes += out["episodes"]
                    counters.env_steps += out["env_steps"]
                    epsilon = out["epsilon"]
                    if out["train_reward"] is not None:
                        train_reward, train_cfe = out["train_reward"], out["train_cfe"]
                    if not acting_done():
                        submit_run(comp)
                    if out["episodes"]:
                        elapsed = max(time.monotonic() - started, 1e-9)
                        row = {"episode": counters.episodes, "env_steps": counters.env_steps,
                               "updates": counters.updates, "epsilon": epsilon,
                               "train_reward": train_reward, "train_cfe": train_cfe,
                               "env_steps_per_s": (counters.env_steps - steps0) / elapsed,
                               "updates_per_s": (counters.updates - updates0) / elapsed,
                               "eval_cfe": history[-1]["cfe"]["mean"] if history else None,
                               "alpha": alpha, "weights_version": counters.weights_version,
                               "actor": out["index"], "replay_size": dict(replay_size),
                               "policy_lag_mean": sum(lags) / len(lags) if lags else None,
                               "restarts": restarts(), **learner_time, **stats}
                        run.append_training(row)
                        if exporter is not None:
                            exporter.update_from_training({
                                **row, "episodes": counters.episodes,
                                "actor_restarts": row["restarts"]["total"]})
                        if on_progress is not None:
                            on_progress({**row, "evaluation": None, "policy_lag": list(lags),
                                         "metrics_port": getattr(exporter, "port", None),
                                         "components": [c.row() for c in
                                                        (learner, *shards, *actors, evaluator)]})
                elif kind == "train":
                    comp.seen(out["pid"])
                    counters.updates = out["updates"]
                    counters.weights_version = max(out["weights_version"], 0)
                    stats, alpha = out["stats"] or stats, out["alpha"]
                    lags = (lags + list(out["policy_lag"]))[-256:]
                    learner_time = {"learner_wait_s": out["wait_seconds"],
                                    "learner_update_s": out["update_seconds"]}
                    if exporter is not None:
                        exporter.update_from_training({"updates": counters.updates,
                                                       "policy_lag": out["policy_lag"],
                                                       **learner_time,
                                                       "weights_version": counters.weights_version,
                                                       "alpha": alpha, **stats})
                    if any(k == "run" for k, _, _ in inflight.values()):
                        submit("train", comp, comp.handle.train.remote(updates_per_call))
                elif kind == "stats":
                    comp.seen(out["pid"])
                    replay_size[str(out["index"])] = out["size"]
                elif kind == "eval":
                    comp.seen(out["pid"] if out else None)
                    if out is not None:
                        latest_eval = evaluation_record(out)
                        if exporter is not None:
                            exporter.update_from_evaluation(latest_eval)
                        if on_progress is not None:
                            on_progress({"episode": counters.episodes, "env_steps": counters.env_steps,
                                         "updates": counters.updates, "evaluation": latest_eval})
            now = time.monotonic()
            busy = {(k, id(c)) for k, c, _ in inflight.values()}
            if counters.updates >= next_eval and ("eval", id(evaluator)) not in busy \
                    and counters.weights_version > 0:
                submit("eval", evaluator,
                       evaluator.handle.evaluate.remote(store, cfg.eval.episodes, cfg.eval.seed))
                next_eval = (counters.updates // interval + 1) * interval
            if now - last_stats > 1.0:
                for s in shards:
                    if ("stats", id(s)) not in busy:
                        submit("stats", s, s.handle.stats.remote())
                last_stats = now
            if now - last_save > checkpoint_every_s or (not checkpointed and counters.updates > 0):
                checkpointed = True       # the first one right after the first updates
                try:
                    save()
                except ray.exceptions.RayTaskError as exc:
                    raise TaskFailed(learner, exc) from exc
                except ACTOR_ERRORS:
                    pass          # the learner died: its pending train call reports and restarts it
                last_save = now
            if not any(k in ("run", "train") for k, _, _ in inflight.values()):
                # acting is over and the learner has nothing left to wait for: drop stats polls
                for ref, (k, _, _) in list(inflight.items()):
                    if k == "stats":
                        inflight.pop(ref)
    except KeyboardInterrupt:
        interrupted = True
    except TaskFailed as failed:
        stop_after_failure(failed, learner, counters, save)
    # ---------------------------------------------------------------- final publish, checkpoint, eval
    for _ in range(2):                # a learner that died at the very end is re-created once
        try:
            counters.weights_version = ray.get(learner.handle.publish.remote(), timeout=120)
            save()
            break
        except ACTOR_ERRORS as exc:
            if not learner.failed(exc):    # the learner has no Ray restarts: make a new one
                learner.recreate()
    final = None
    if not interrupted:
        if not history or history[-1]["updates"] != counters.updates:
            out = None
            for _ in range(2):
                try:
                    out = ray.get(evaluator.handle.evaluate.remote(store, cfg.eval.episodes,
                                                                   cfg.eval.seed))
                    break
                except ACTOR_ERRORS as exc:
                    evaluator.failed(exc)
            if out is not None:
                evaluation_record(out)
        if history:
            final = {k: history[-1][k] for k in METRIC_NAMES + DIAGNOSTIC_NAMES if k in history[-1]}
        try:
            save()             # again, with the final evaluation counted
        except ACTOR_ERRORS:
            pass               # the learner died after the final checkpoint above: that one stays
    comps = [c.row() for c in (learner, *shards, *actors, evaluator)]
    return DistributedResult(counters=counters, final=final, history=history,
                             interrupted=interrupted, restarts=restarts(), components=comps)


# ------------------------------------------------------------------------------------ CLI

def build_parser() -> argparse.ArgumentParser:
    from sagmcs.cli.common import add_config_args, port, positive_float, positive_int
    p = argparse.ArgumentParser(prog="sagmcs train", description="distributed training on Ray "
                                "(use --serial for the single-process trainer)")
    add_config_args(p)
    p.add_argument("--num-actors", type=positive_int, help="rollout actors (services.num_actors)")
    p.add_argument("--envs-per-actor", type=positive_int, help="services.envs_per_actor")
    p.add_argument("--num-shards", type=positive_int, help="replay shards (services.num_shards)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--episodes", type=positive_int, help="training episodes (learning.episodes)")
    group.add_argument("--duration", type=positive_float,
                       help="train for this many seconds instead")
    p.add_argument("--address", help="join a Ray cluster (auto or HOST:PORT) instead of starting one")
    p.add_argument("--run-dir", help="run directory (default runs/<preset>-<time>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir")
    p.add_argument("--metrics-port", type=port, help="serve Prometheus metrics on this port "
                   "(0: a free one) at services.bind_host while training")
    p.add_argument("--grpc-port", type=port, help="serve the gRPC query API on this port "
                   "(0: a free one) at services.bind_host while training")
    from services.grpc_server import add_security_args
    add_security_args(p)
    p.add_argument("--json", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    from sagmcs.cli.common import UsageError, config_from_args, console, stop_on_signals
    from sagmcs.cli.train_commands import report_training
    from sagmcs.config import ConfigError

    args = build_parser().parse_args(argv)
    try:
        extra = [] if args.envs_per_actor is None else [f"services.envs_per_actor={args.envs_per_actor}"]
        if extra:
            args.set = (args.set or []) + extra
        cfg = config_from_args(args)
        from services.grpc_server import security_from_args
        token, tls = security_from_args(args, cfg.services.bind_host if args.grpc_port is not None
                                        else "127.0.0.1")     # no API served: nothing to guard
        run_dir = Path(args.run_dir or f"runs/{cfg.preset}-{time.strftime('%Y%m%d-%H%M%S')}")

        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
        total = None if args.duration is not None else with_episodes(cfg, args.episodes).learning.episodes
        columns = (TextColumn("[bold]train[/]"), BarColumn(),
                   TextColumn("{task.completed}/{task.total} ep" if total else "{task.completed} ep"),
                   TextColumn("{task.fields[status]}"), TimeElapsedColumn())
        with Progress(*columns, console=console(stderr=True), disable=args.json) as progress:
            task = progress.add_task("train", total=total, status="starting Ray")

            def on_progress(row):
                if row.get("evaluation") is not None:
                    return
                cfe = "–" if row.get("eval_cfe") is None else f"{row['eval_cfe']:.3f}"
                progress.update(task, completed=row["episode"], status=(
                    f"{row['env_steps_per_s']:,.0f} env steps/s  {row['updates_per_s']:.1f} upd/s  "
                    f"eval CFE {cfe}  α {row.get('alpha', float('nan')):.4f}  "
                    f"restarts {row['restarts']['total']}"))

            try:
                with stop_on_signals() as stopped:
                    result = train_distributed(
                        cfg, run_dir, args.num_actors, args.num_shards, args.episodes,
                        args.duration, args.address, args.resume, on_progress,
                        metrics_port=args.metrics_port, grpc_port=args.grpc_port,
                        grpc_token=token, grpc_tls=tls)
            except BaseException:
                if not progress.tasks[0].completed:
                    progress.live.transient = True   # failed at start-up: the error line, no bar
                raise
    except (UsageError, ConfigError, ValueError, OSError) as exc:
        print(f"sagmcs train: error: {exc}", file=sys.stderr)
        return 2
    except TrainingFailed as exc:
        print(f"sagmcs train: error: {exc}; run directory {run_dir}", file=sys.stderr)
        return 1
    code = report_training(with_episodes(cfg, args.episodes), result, run_dir, args.json,
                           extra={"restarts": result.restarts, "components": result.components},
                           footer=f"  (restarts: {result.restarts['total']})")
    return 128 + stopped["signal"] if result.interrupted and stopped["signal"] else code


__all__ = ["train_distributed", "DistributedResult", "TrainingFailed", "start_ray", "main",
           "build_parser"]


if __name__ == "__main__":
    sys.exit(main())
