"""The driver of distributed training (DESIGN §4.1, §4.5): starts a local Ray cluster (loopback,
capped object store) or joins one, builds replay shards, the weights store, the learner, the
rollout actors and the evaluator from one config, drives the loop, supervises (restarts what dies,
counts restarts), evaluates every ``eval.interval_updates`` updates, writes the run directory like
the serial trainer and a final checkpoint on exit and on Ctrl-C.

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
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import ray

from sagmcs.config import Config
from sagmcs.train.loop import Counters, TrainingLoop
from sagmcs.train.rundir import RunDir
from sagmcs.train.serial import with_episodes
from services.driver import DistributedResult, Driver, Service
from services.placement import LEARNER_NICE, CorePlan, learner_threads, plan_cores
from services.supervision import Component, TrainingFailed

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
    """A :class:`services.grpc_server.TlsConfig` for the gRPC API."""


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
            loop = TrainingLoop(cfg, run, counters, on_progress, duration, tensorboard)
            driving = True
            driver = Driver(cfg, run, service, loop, max(1, round(cfg.updates_per_episode)),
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


def build_service(cfg: Config, run: RunDir, resume: bool, plan: CorePlan | None = None) -> Service:
    """The weights store, ``services.num_shards`` replay shards, the learner,
    ``services.num_actors`` rollout actors and the evaluator, each a supervised
    :class:`Component` pinned to its cores of ``plan`` (None: not pinned); waits until every one
    answers."""
    from sagmcs.models import build_model
    from services.evaluator import EvaluatorActor
    from services.learner import LearnerActor, batches_per_call
    from services.replay_shard import ReplayShard, shard_capacity
    from services.rollout import RolloutActor, WeightsStore

    ln, S = cfg.learning, cfg.services.num_shards
    hidden = getattr(build_model(cfg.model, cfg.env), "hidden_size", 0)
    capacity = shard_capacity(cfg, S, hidden)
    spi = cfg.replay.samples_per_insert
    per_call = -(-ln.batch_size * batches_per_call(cfg) // S)      # rows a shard renders per call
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
        max(1, round(cfg.updates_per_episode)),
        resume or run.latest_checkpoint() is not None,     # a re-created learner resumes
        version_floor=floor[0], threads=threads, helper_cpus=others,
        shard_targets=cfg.services.shard_targets and gpus == 0), mine,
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
            from services.metrics import MetricsExporter
            exporter = MetricsExporter(shards=len(service.shards))
            try:
                exporter.port = ports["metrics_port"] = exporter.start_http(host, metrics_port)
            except OSError as exc:
                raise OSError(f"metrics: cannot bind {host}:{metrics_port} "
                              f"({exc.strerror or exc})") from None
            print(f"Prometheus metrics on http://{host}:{ports['metrics_port']}/metrics",
                  file=sys.stderr)
        if grpc_port is not None:
            from services.grpc_server import serve
            from services.run_source import RunDirSource
            from services.rollout import fetch_weights
            source = RunDirSource(run.path, components=lambda: [
                {"name": c.name, "state": c.state, "pid": c.pid or 0, "restarts": c.restarts}
                for c in service.components()],
                weights=lambda: fetch_weights(service.store, -2, timeout=10.0))  # the latest
            server, ports["grpc_port"] = serve(source, host=host, port=grpc_port,
                                               token=endpoints.token, tls=endpoints.tls)
            print(f"gRPC API on {host}:{ports['grpc_port']}", file=sys.stderr)
        yield exporter, ports
    finally:
        if exporter is not None:
            exporter.stop_http()
        if server is not None:
            server.stop(1.0)


# ------------------------------------------------------------------------------------ CLI

def main(argv: list[str] | None = None) -> int:
    """``python -m services.launcher …`` = ``sagmcs train …`` (distributed unless --serial)."""
    from services.cli import main as cli_main
    return cli_main(["train", *(sys.argv[1:] if argv is None else argv)])


#: At and below this many CPUs the learner cannot have a core of its own (services.pin_cores), and
#: the serial trainer outran the service in every `bench system` run that shared the cores
#: (0.59–0.85× on 2 cores unpinned, docs/benchmarks.md): the learner is the bottleneck.
FEW_CORES = 1


def few_cores_note(address: str | None, cpus: int | None) -> str | None:
    """A one-line hint for a local cluster on a machine where ``--serial`` trains faster."""
    if address is not None or cpus is None or cpus > FEW_CORES:
        return None
    return (f"sagmcs train: note: on {cpus} CPU{'s' if cpus > 1 else ''} the serial trainer "
            "(--serial) runs more env steps/s than the distributed service (docs/benchmarks.md)")


def run_from_args(args) -> int:
    """``sagmcs train`` (without --serial) with parsed arguments: the progress bar, the run and
    the final table; bad input is one line and exit 2."""
    from sagmcs.cli.common import UsageError, config_from_args, stop_on_signals
    from sagmcs.cli.train_commands import report_training
    from sagmcs.config import ConfigError
    from sagmcs.learning.learner import check_precision
    from services.flags import CONFIG_PORT
    from services.grpc_server import security_from_args

    run_dir = None
    try:
        for flag in ("envs_per_actor", "num_actors", "num_shards"):
            if getattr(args, flag) is not None:
                args.set = (args.set or []) + [f"services.{flag}={getattr(args, flag)}"]
        if getattr(args, "threads", None):
            args.set = (args.set or []) + [f"services.learner_threads={args.threads}"]
        cfg = with_episodes(config_from_args(args), args.episodes)
        check_precision(cfg)
        host = args.host or cfg.services.bind_host
        metrics_port = cfg.services.metrics_port if args.metrics_port == CONFIG_PORT else args.metrics_port
        grpc_port = cfg.services.grpc_port if args.grpc_port == CONFIG_PORT else args.grpc_port
        token, tls = security_from_args(args, host if grpc_port is not None
                                        else "127.0.0.1")     # no API served: nothing to guard
        run_dir = Path(args.run_dir or f"runs/{cfg.preset}-{time.strftime('%Y%m%d-%H%M%S')}")
        total = None if args.duration is not None else cfg.learning.episodes
        note = few_cores_note(args.address, os.cpu_count())
        with _progress_bar(total, args.json, note) as (progress, on_progress):
            try:
                with stop_on_signals() as stopped:
                    result = train_distributed(
                        cfg, run_dir, resume=args.resume, duration=args.duration,
                        address=args.address, on_progress=on_progress,
                        endpoints=Endpoints(metrics_port, grpc_port, host, token, tls),
                        tensorboard=args.tensorboard)
            except BaseException:
                if not progress.tasks[0].completed:
                    progress.live.transient = True   # failed at start-up: the error line, no bar
                raise
    except (UsageError, ConfigError, ValueError, OSError) as exc:
        print(f"sagmcs train: error: {exc}", file=sys.stderr)
        return 2
    except TrainingFailed as exc:
        kept = run_dir is not None and (run_dir / "config.json").exists()
        where = f"; run directory {run_dir}" if kept else ""
        print(f"sagmcs train: error: {exc}{where}", file=sys.stderr)
        return 1
    code = report_training(cfg, result, run_dir, args.json,
                           extra={"restarts": result.restarts, "components": result.components},
                           footer=f"  (restarts: {result.restarts['total']})")
    return 128 + stopped["signal"] if result.interrupted and stopped["signal"] else code


@contextlib.contextmanager
def _progress_bar(total: int | None, disabled: bool, note: str | None = None):
    """The training bar on stderr; ``note`` is printed above it once training has started."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from sagmcs.cli.common import TrainingStatus, console
    status = TrainingStatus()
    columns = (TextColumn("[bold]train[/]"), BarColumn(),
               TextColumn("{task.completed}/{task.total} ep" if total else "{task.completed} ep"),
               TextColumn("{task.fields[status]}"), TimeElapsedColumn())
    with Progress(*columns, console=console(stderr=True), disable=disabled) as progress:
        task = progress.add_task("train", total=total, status="starting Ray")

        def on_progress(row):
            nonlocal note
            if note is not None:
                progress.console.print(note, markup=False, highlight=False, soft_wrap=True)
                note = None
            progress.update(task, completed=row["episode"], status=status(row))

        yield progress, on_progress


__all__ = ["train_distributed", "DistributedResult", "TrainingFailed", "start_ray", "main",
           "run_from_args", "build_service", "learner_gpus"]


if __name__ == "__main__":
    sys.exit(main())
