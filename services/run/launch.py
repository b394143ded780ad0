"""Launching distributed training (DESIGN §4.1, §4.5): starts a local Ray cluster (loopback,
capped object store) or joins one, builds replay shards, the weights store, the learner, the
rollout actors and the evaluator from one config, serves the metrics and the gRPC API, and hands
them to :class:`services.run.driver.Driver`, which drives the loop. The run directory is the serial
trainer's; a final checkpoint is written on exit and on Ctrl-C.

    result = train_distributed(load_config("tiny"), "runs/tiny",
                               endpoints=Endpoints(metrics_port=9100, grpc_port=50051))

Only loops and data movement live here; the maths is ``sagmcs``'s.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import ray

from sagmcs.config import Config
from sagmcs.train.loop import Counters, TrainingLoop
from sagmcs.train.rundir import RunDir
from services.run.driver import DistributedResult, Driver, Service
from services.run.placement import LEARNER_NICE, CorePlan, learner_threads, plan_cores
from services.run.supervision import Component, TrainingFailed

#: Object store cap of a local cluster (DESIGN §4.6).
OBJECT_STORE_BYTES = 1_000_000_000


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
            _start_local(num_cpus or os.cpu_count() or 2)
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous)
            if previous_term is not None:
                signal.signal(signal.SIGTERM, previous_term)
    return True


#: Ray waits a fixed 30 s for a new local node to register; on a loaded machine it may not.
LOCAL_START_TRIES = 3


def _start_local(num_cpus: int) -> None:
    """A new local cluster (address="local": even when `ray start` left one running here) on
    loopback, retried when its node did not register in Ray's 30 s."""
    for attempt in range(1, LOCAL_START_TRIES + 1):
        try:
            ray.init(address="local", num_cpus=num_cpus, object_store_memory=OBJECT_STORE_BYTES,
                     include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
            return
        except Exception as exc:
            if "timed out during startup" not in str(exc) or attempt == LOCAL_START_TRIES:
                raise
            ray.shutdown()
            print(f"sagmcs: the local Ray node did not start in time (try {attempt} of "
                  f"{LOCAL_START_TRIES}); starting it again", file=sys.stderr)


@dataclass(frozen=True)
class Endpoints:
    """What a run serves while it trains (None: not served)."""

    metrics_port: int | None = None
    """Prometheus /metrics from the driver (0: a free port)."""
    grpc_port: int | None = None
    """The ``sagmcs.v1.Evaluator`` API over the live run directory (0: a free port)."""
    host: str | None = None
    """Interface both bind (None: ``services.bind_host``)."""
    token: str | None = None
    """Bearer token the gRPC API requires."""
    tls: Any = None
    """A :class:`services.api.grpc_server.TlsConfig` for the gRPC API."""


def train_distributed(cfg: Config, run_dir: str | Path, *, resume: bool = False,
                      duration: float | None = None, address: str | None = None,
                      endpoints: Endpoints = Endpoints(),
                      on_progress: Callable[[dict[str, Any]], None] | None = None,
                      tensorboard: bool = False) -> DistributedResult:
    """Trains ``cfg`` into ``run_dir`` until ``learning.episodes`` are played or for
    ``duration`` seconds, with ``services.num_actors`` rollout actors and
    ``services.num_shards`` replay shards, on the Ray cluster at ``address`` (None: a new local
    one). ``endpoints`` says what it serves meanwhile; the row passed to ``on_progress`` carries
    the bound ``metrics_port`` and ``grpc_port``, and the gRPC status every component's state, pid
    and restarts. ``tensorboard`` also writes the curves to ``run_dir/tensorboard``."""
    _check_arguments(cfg, duration, endpoints)
    check_ports_free(endpoints, cfg.services.bind_host)
    run = RunDir(run_dir)
    run.prepare(cfg, resume=resume, by_episodes=duration is None)
    started_ray = driving = False
    try:
        payload = None
        if resume:      # a checkpoint that does not load: one line here, not a failed learner
            from sagmcs.train.checkpoint import load_checkpoint
            _, payload = load_checkpoint(run.latest_checkpoint(), expect=cfg)
        started_ray = start_ray(address)
        service = build_service(cfg, run, resume, plan_cores(cfg))
        if payload is not None:
            restore_replay(service, payload, run.latest_checkpoint())
        with _endpoints(service, run, endpoints, cfg.services.bind_host) as (exporter, ports):
            counters = Counters()
            stored = ray.get(service.learner.handle.resumed_counters.remote()) if resume else {}
            if stored:
                counters = Counters(**{k: int(stored.get(k, 0)) for k in vars(counters)})
            # until the learner's first update the rows carry the checkpoint's temperature
            alpha = ((payload or {}).get("learner") or {}).get("alpha")
            alpha = None if alpha is None else float(alpha)     # MAAC's is fixed: none stored
            loop = TrainingLoop(cfg, run, counters, on_progress, duration, tensorboard, alpha=alpha)
            driving = True
            driver = Driver(cfg, run, service, loop, updates_per_call(cfg),
                            exporter, lambda: ports)
            return driver.run()
    except BaseException:
        if not (resume or driving):
            run.discard()     # a new run that failed to start: the same command can run again
        raise
    finally:
        if started_ray:
            ray.shutdown()


def restore_replay(service: Service, payload: dict[str, Any], path: Path) -> None:
    """Loads the checkpoint's shard contents into the new shards before any actor runs, so the
    learner's first update needs no refill; without them (an older checkpoint, another shard
    count, learning.checkpoint_replay=false) one line says that the replay refills."""
    states = (payload.get("replay") or {}).get("shards")
    if states is not None and len(states) == len(service.shards):
        ray.get([s.handle.restore.remote(state) for s, state in zip(service.shards, states)])
    elif payload.get("counters", {}).get("env_steps"):
        why = "holds no replay" if states is None else f"holds {len(states)} replay shards, " \
              f"not {len(service.shards)}"
        print(f"sagmcs train: notice: {path} {why}: the replay refills from scratch",
              file=sys.stderr)


def _check_arguments(cfg: Config, duration: float | None, endpoints: Endpoints) -> None:
    if cfg.learning.demo_fraction > 0:
        raise ValueError("learning.demo_fraction: demonstrations are a serial-trainer option for "
                         "now; train with --serial or set it to 0")
    if duration is not None and not 0 < duration < float("inf"):     # nan fails both
        raise ValueError(f"duration: expected seconds > 0, got {duration}")
    for name in ("metrics_port", "grpc_port"):
        value = getattr(endpoints, name)
        if value is not None and not 0 <= value <= 65535:
            raise ValueError(f"{name}: expected a port in [0, 65535], got {value}")


def check_ports_free(endpoints: Endpoints, default_host: str) -> None:
    """Fails at once, with the error the servers would give, when a fixed port of ``endpoints``
    is taken: before Ray and the actors start (~20 s on 2 cores), not after. The servers bind
    again later; a port taken in between fails there, with the same message."""
    from services.api.ports import check_port_free
    host = endpoints.host or default_host
    for what, port in (("metrics", endpoints.metrics_port), ("gRPC", endpoints.grpc_port)):
        check_port_free(what, host, port)


def updates_per_call(cfg: Config) -> int:
    """Updates the driver asks of the learner per ``train`` call: one stored episode's worth."""
    return max(1, round(cfg.updates_per_episode))


def publish_every(cfg: Config) -> int:
    """Updates between the learner's weight publications: one stored episode's worth too, so the
    actors act on weights at most about an episode behind."""
    return max(1, round(cfg.updates_per_episode))


def build_service(cfg: Config, run: RunDir, resume: bool, plan: CorePlan | None = None) -> Service:
    """The weights store, ``services.num_shards`` replay shards, the learner,
    ``services.num_actors`` rollout actors and the evaluator, each a supervised
    :class:`Component` pinned to its cores of ``plan`` (None: not pinned); waits until every one
    answers."""
    from sagmcs.train.builder import Builder
    from services.actors.evaluator import EvaluatorActor
    from services.actors.learner import LearnerActor, batches_per_call, rows_per_learner
    from services.actors.replay_shard import ReplayShard, shard_capacity
    from services.actors.rollout import RolloutActor
    from services.actors.weights import WeightsStore

    ln, S = cfg.learning, cfg.services.num_shards
    hidden = Builder(cfg).recurrent_size
    capacity = shard_capacity(cfg, S, hidden)
    spi = cfg.replay.samples_per_insert
    per_call = -(-rows_per_learner(cfg) * batches_per_call(cfg) // S)   # rows a shard renders a call
    min_size = max(-(-cfg.replay.min_size // S), per_call + 1)
    error_buffer = max(spi * max(cfg.services.envs_per_actor * cfg.env.episode_length,
                                 ln.batch_size) * 2.0, 2.0 * per_call)
    mine, others = (plan.learner, plan.others) if plan else (None, None)
    threads = learner_threads(cfg, plan)
    store = WeightsStore.remote()
    shards = [Component(f"shard-{i}", lambda i=i: ReplayShard.remote(
        cfg, i, capacity, hidden, min_size, spi, error_buffer, seed=ln.seed), others)
        for i in range(S)]
    gpus = learner_gpus(cfg)
    floor = [0]          # the highest weights version seen, for a re-created learner
    learner = Component("learner", lambda: LearnerActor.options(num_gpus=gpus).remote(
        cfg, str(run.path), store, [s.handle for s in shards],
        publish_every(cfg),
        resume or run.latest_checkpoint() is not None,     # a re-created learner resumes
        version_floor=floor[0], threads=threads, helper_cpus=others,
        shard_targets=cfg.services.shard_targets and gpus == 0, gpus=gpus), mine,
        LEARNER_NICE if plan else None)
    actors = [Component(f"rollout-{i}", lambda i=i: RolloutActor.remote(cfg, i), others)
              for i in range(cfg.services.num_actors)]
    service = Service(store, shards, learner, actors,
                      Component("evaluator", lambda: EvaluatorActor.remote(cfg), others), floor)
    components = service.components()
    for c in components:
        try:
            c.seen(ray.get(c.handle.pid.remote()))
        except ray.exceptions.RayActorError as exc:     # its constructor raised: a bug
            raise TrainingFailed(f"{c.name} failed to start: {_last_line(exc)}") from None
    return service


def _last_line(exc: BaseException) -> str:
    """``Type: message`` of the error at the end of a Ray actor's creation traceback."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    kind, _, message = (lines[-1] if lines else type(exc).__name__).partition(": ")
    return f"{kind.rsplit('.', 1)[-1]}: {message}" if message else kind


def learner_gpus(cfg: Config) -> int:
    """GPUs the learner actor asks Ray for: 1 for ``learning.device=cuda``, and for ``auto`` when
    the cluster has one; 0 otherwise (rollout actors and the evaluator always act on CPU)."""
    have = ray.cluster_resources().get("GPU", 0)
    if cfg.learning.device == "cuda" and have < 1:
        raise ValueError("learning.device: cuda, but the Ray cluster has no GPU; use auto or cpu")
    return 1 if cfg.learning.device == "cuda" or (cfg.learning.device == "auto" and have >= 1) else 0


@contextlib.contextmanager
def _endpoints(service: Service, run: RunDir, endpoints: Endpoints, default_host: str):
    """The Prometheus exporter and the gRPC API while training runs: yields (exporter or None,
    {"metrics_port": …, "grpc_port": …} of what is served)."""
    exporter = server = None
    ports: dict[str, int] = {}
    host, metrics_port, grpc_port = (endpoints.host or default_host, endpoints.metrics_port,
                                     endpoints.grpc_port)
    try:
        if metrics_port is not None:
            from services.api.metrics import MetricsExporter
            exporter = MetricsExporter(shards=len(service.shards))
            try:
                exporter.port = ports["metrics_port"] = exporter.start_http(host, metrics_port)
            except OSError as exc:
                raise OSError(f"metrics: cannot bind {host}:{metrics_port} "
                              f"({exc.strerror or exc})") from None
            print(f"Prometheus metrics on http://{host}:{ports['metrics_port']}/metrics",
                  file=sys.stderr)
        if grpc_port is not None:
            from services.api.grpc_server import serve
            from services.api.run_source import RunDirSource
            from services.actors.weights import EVALUATION, fetch_weights
            source = RunDirSource(run.path, components=lambda: [
                {k: row[k] for k in ("name", "state", "pid", "restarts")} for row in service.rows()],
                weights=lambda: fetch_weights(service.store, -2, timeout=10.0,
                                              which=EVALUATION))          # the latest policy
            server, ports["grpc_port"] = serve(source, host=host, port=grpc_port,
                                               token=endpoints.token, tls=endpoints.tls)
            print(f"gRPC API on {host}:{ports['grpc_port']}", file=sys.stderr)
        yield exporter, ports
    finally:
        if exporter is not None:
            exporter.stop_http()
        if server is not None:
            server.stop(1.0)


__all__ = ["train_distributed", "DistributedResult", "TrainingFailed", "start_ray", "Endpoints",
           "build_service", "restore_replay", "learner_gpus"]
