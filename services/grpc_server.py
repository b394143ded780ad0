"""The gRPC query API (DESIGN §4.4): ``sagmcs.v1.Evaluator`` plus the standard health service and
server reflection, so ``grpcurl -plaintext 127.0.0.1:PORT list`` works.

The servicer reads everything from an :class:`EvaluationSource`; nothing here knows about Ray.
:class:`RunDirSource` serves a run directory (the serial trainer's, or the distributed one's); the
Ray evaluator actor passes a source of its own.

    server, port = serve(RunDirSource("runs/tiny"))          # 127.0.0.1, a free port
    ...
    server.stop(grace=1.0)

Errors: INVALID_ARGUMENT names the field (``episodes: …``), RESOURCE_EXHAUSTED beyond
``max_streams`` concurrent WatchEvaluations streams or ``max_evaluations`` concurrent Evaluate
calls, UNAUTHENTICATED without the bearer token (when one is set; the health service stays open for
probes), NOT_FOUND before the first evaluation, FAILED_PRECONDITION when there is nothing to
evaluate yet.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import logging
import math
import os
import threading
import time
from concurrent import futures
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Protocol, runtime_checkable

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from services.api import evaluator_pb2 as pb
from services.api import evaluator_pb2_grpc as pb_grpc

log = logging.getLogger(__name__)

#: Full name of the query service, as reflection and the health service know it.
SERVICE_NAME = pb.DESCRIPTOR.services_by_name["Evaluator"].full_name
#: Metric names of an evaluation, in Table 1's order (the fields of ``sagmcs.v1.Metrics``).
METRIC_NAMES = tuple(f.name for f in pb.Metrics.DESCRIPTOR.fields)
COUNTER_NAMES = tuple(f.name for f in pb.Counters.DESCRIPTOR.fields)
#: Methods a bearer token does not guard (liveness probes must work without it).
UNGUARDED_PREFIXES = ("/grpc.health.v1.Health/",)
#: Most evaluations one ListEvaluations answer holds.
MAX_LIST = 10_000


class NotReady(Exception):
    """The source has nothing to answer yet (no checkpoint, no weights); FAILED_PRECONDITION."""


@runtime_checkable
class EvaluationSource(Protocol):
    """What the servicer reads. Each method may be called from several threads at once.

    ``status()`` → ``{"counters": {env_steps, episodes, updates, weights_version, evaluations},
    "components": [{"name", "state", "pid", "restarts"}, …], "run_dir": str, "config_hash": str}``
    (only "counters" is required).

    ``history()`` → the evaluation records, oldest first, as in ``evaluations.jsonl``: step,
    episode, updates, weights_version, time and ``{"mean", "std"}`` for each metric.

    ``evaluate(episodes, seed, dropout)`` → one record of the current policy: ``{"mean", "std"}``
    per metric plus weights_version, updates, seed and comm_dropout as used. ``seed`` or
    ``dropout`` None means the run's own (``eval.seed``, ``env.comm_dropout``). Raises
    :class:`NotReady` when there is nothing to evaluate yet.
    """

    def status(self) -> dict[str, Any]: ...

    def history(self) -> list[dict[str, Any]]: ...

    def evaluate(self, episodes: int, seed: int | None, dropout: float | None) -> dict[str, Any]: ...


# ------------------------------------------------------------------------------ run directory

def _stat_key(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


def _last_jsonl_row(path: Path, tail_bytes: int = 1 << 16) -> dict[str, Any] | None:
    """The last complete JSON line of a file, reading only its tail."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - tail_bytes))
            lines = f.read().splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(row, dict):
            return row
    return None


class RunDirSource:
    """An :class:`EvaluationSource` backed by a run directory (``sagmcs.train.rundir.RunDir``).

    The counters are the latest checkpoint's, moved forward by the newest ``training.jsonl`` row and
    evaluation (checkpoints are written every few minutes, those files every episode batch).
    ``evaluate()`` loads the latest checkpoint (cached until it changes) and runs
    ``sagmcs.train.serial.evaluate_network`` in this process. ``components`` (optional) returns
    extra component rows for the status.
    """

    def __init__(self, run_dir: str | Path,
                 components: Callable[[], list[dict[str, Any]]] | None = None):
        from sagmcs.train.rundir import RunDir

        self.run = RunDir(run_dir)
        self._components = components
        self._lock = threading.Lock()
        self._history: tuple[Any, list[dict[str, Any]]] = (None, [])
        self._checkpoint: tuple[Any, Any, dict[str, Any] | None] = (None, None, None)
        self._started = time.time()

    # -- cached reads
    def history(self) -> list[dict[str, Any]]:
        from sagmcs.train.rundir import read_jsonl

        key = _stat_key(self.run.evaluations_file)
        with self._lock:
            if key is None:
                self._history = (None, [])
            elif key != self._history[0]:
                rows = [r for r in read_jsonl(self.run.evaluations_file) if isinstance(r, dict)]
                self._history = (key, rows)
            return list(self._history[1])

    def _load_checkpoint(self):
        """(config, payload) of the latest checkpoint, or (None, None) when there is none."""
        from sagmcs.train.checkpoint import load_checkpoint

        path = self.run.latest_checkpoint()
        key = None if path is None else _stat_key(path)
        with self._lock:
            if key is not None and key == self._checkpoint[0]:
                return self._checkpoint[1], self._checkpoint[2]
        if key is None:
            return None, None
        cfg, payload = load_checkpoint(path)
        with self._lock:
            self._checkpoint = (key, cfg, payload)
        return cfg, payload

    def _config_hash(self) -> str:
        try:
            return str(json.loads(self.run.config_file.read_text()).get("config_hash", ""))
        except (OSError, ValueError, AttributeError):
            return ""

    # -- EvaluationSource
    def status(self) -> dict[str, Any]:
        seen: dict[str, list[int]] = {k: [0] for k in COUNTER_NAMES}

        def note(key: str, value: Any) -> None:
            if isinstance(value, (int, float)) and not isinstance(value, bool) \
                    and math.isfinite(value):
                seen[key].append(int(value))

        try:
            _, payload = self._load_checkpoint()
        except Exception as exc:   # a torn or foreign checkpoint must not break the status
            log.warning("status: %s", exc)
            payload = None
        for k, v in ((payload or {}).get("counters") or {}).items():
            if k in seen:
                note(k, v)
        row = _last_jsonl_row(self.run.training_file) or {}
        note("env_steps", row.get("env_steps"))
        note("episodes", row.get("episode"))
        note("updates", row.get("updates"))
        history = self.history()
        if history:
            last = history[-1]
            note("env_steps", last.get("step"))
            note("episodes", last.get("episode"))
            note("updates", last.get("updates"))
            note("weights_version", last.get("weights_version"))
        note("evaluations", len(history))
        counters = {k: max(v) for k, v in seen.items()}
        components = [{"name": "evaluator", "state": "running", "pid": os.getpid(), "restarts": 0}]
        if self._components is not None:
            components += list(self._components())
        return {"counters": counters, "components": components, "run_dir": str(self.run.path),
                "config_hash": self._config_hash()}

    def evaluate(self, episodes: int, seed: int | None, dropout: float | None) -> dict[str, Any]:
        from sagmcs.env.metrics import summarize
        from sagmcs.train.serial import evaluate_network

        cfg, payload = self._load_checkpoint()
        if payload is None:
            raise NotReady(f"no checkpoint yet in {self.run.path}")
        learner = payload["learner"]
        alpha = learner.get("alpha", cfg.learning.alpha_init)
        alpha = float(alpha.item() if hasattr(alpha, "item") else alpha)
        seed = cfg.eval.seed if seed is None else int(seed)
        dropout = cfg.env.comm_dropout if dropout is None else float(dropout)
        results = evaluate_network(cfg, learner["model"], alpha, episodes, seed, dropout)
        counters = payload.get("counters", {})
        return {**summarize(results), "weights_version": int(counters.get("weights_version", 0)),
                "updates": int(counters.get("updates", 0)), "episodes": episodes, "seed": seed,
                "comm_dropout": dropout}


# ------------------------------------------------------------------------------ conversions

def _metric(record: dict[str, Any], name: str) -> pb.Metric:
    value = record.get(name)
    if value is None and isinstance(record.get("metrics"), dict):
        value = record["metrics"].get(name)
    if isinstance(value, dict):
        return pb.Metric(mean=float(value.get("mean", 0.0)), std=float(value.get("std", 0.0)))
    if isinstance(value, (int, float)):
        return pb.Metric(mean=float(value), std=0.0)
    return pb.Metric()


def metrics_to_proto(record: dict[str, Any]) -> pb.Metrics:
    return pb.Metrics(**{name: _metric(record, name) for name in METRIC_NAMES})


def evaluation_to_proto(record: dict[str, Any], index: int) -> pb.Evaluation:
    return pb.Evaluation(index=index, step=int(record.get("step", 0)),
                         episode=int(record.get("episode", 0)), updates=int(record.get("updates", 0)),
                         weights_version=int(record.get("weights_version", 0)),
                         time=float(record.get("time", 0.0)), metrics=metrics_to_proto(record))


def status_to_proto(status: dict[str, Any]) -> pb.GetStatusResponse:
    counters = status.get("counters", {})
    components = [pb.Component(name=str(c.get("name", "")), state=str(c.get("state", "")),
                               pid=int(c.get("pid") or 0), restarts=int(c.get("restarts") or 0))
                  for c in status.get("components", [])]
    return pb.GetStatusResponse(
        counters=pb.Counters(**{k: int(counters.get(k, 0) or 0) for k in COUNTER_NAMES}),
        components=components, run_dir=str(status.get("run_dir", "") or ""),
        config_hash=str(status.get("config_hash", "") or ""), time=time.time())


# ------------------------------------------------------------------------------ servicer

def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0][:300]}" if text else type(exc).__name__


class _Once:
    """Calls ``fn`` on the first call only (thread-safe)."""

    def __init__(self, fn: Callable[[], None]):
        self._fn, self._lock, self._done = fn, threading.Lock(), False

    def __call__(self) -> None:
        with self._lock:
            if self._done:
                return
            self._done = True
        self._fn()


class EvaluatorServicer(pb_grpc.EvaluatorServicer):
    """``sagmcs.v1.Evaluator`` over an :class:`EvaluationSource`."""

    def __init__(self, source: EvaluationSource, max_streams: int = 8, max_episodes: int = 64,
                 max_evaluations: int = 1, poll_interval: float = 0.5):
        if max_streams < 0 or max_episodes < 1 or max_evaluations < 1:
            raise ValueError("max_streams must be >= 0, max_episodes and max_evaluations >= 1")
        if not 0.0 < poll_interval <= 10.0:
            raise ValueError(f"poll_interval: must be in (0, 10] seconds, got {poll_interval}")
        self.source = source
        self.max_streams = int(max_streams)
        self.max_episodes = int(max_episodes)
        self.max_evaluations = int(max_evaluations)
        self.poll_interval = float(poll_interval)
        self._lock = threading.Lock()
        self._streams = 0
        self._evaluations = 0
        self._stopped = threading.Event()

    @property
    def active_streams(self) -> int:
        with self._lock:
            return self._streams

    def stop(self) -> None:
        """Ends every WatchEvaluations stream at its next poll."""
        self._stopped.set()

    def _source_call(self, context, fn, *args):
        try:
            return fn(*args)
        except NotReady as exc:
            code, message = grpc.StatusCode.FAILED_PRECONDITION, str(exc) or "not ready"
        except Exception as exc:  # one line to the client, the traceback to the server log
            from sagmcs.train.checkpoint import CheckpointError

            if isinstance(exc, CheckpointError):
                code, message = grpc.StatusCode.FAILED_PRECONDITION, str(exc)
            else:
                log.exception("evaluation source failed")
                code, message = grpc.StatusCode.INTERNAL, _one_line(exc)
        context.abort(code, message)

    # -- RPCs
    def GetStatus(self, request, context):
        return status_to_proto(self._source_call(context, self.source.status))

    def GetLatestEvaluation(self, request, context):
        history = self._source_call(context, self.source.history)
        if not history:
            context.abort(grpc.StatusCode.NOT_FOUND, "no evaluation yet")
        return evaluation_to_proto(history[-1], len(history) - 1)

    def ListEvaluations(self, request, context):
        since = request.since_updates if request.HasField("since_updates") else None
        if since is not None and since < 0:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT,
                          f"since_updates: must be >= 0, got {since}")
        if request.limit < 0:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, f"limit: must be >= 0, got {request.limit}")
        history = self._source_call(context, self.source.history)
        rows = [(i, r) for i, r in enumerate(history)
                if since is None or int(r.get("updates", 0)) >= since]
        limit = min(request.limit or MAX_LIST, MAX_LIST)
        rows = rows[-limit:]
        return pb.ListEvaluationsResponse(evaluations=[evaluation_to_proto(r, i) for i, r in rows],
                                          total=len(history))

    def WatchEvaluations(self, request, context) -> Iterator[pb.Evaluation]:
        with self._lock:
            admitted = self._streams < self.max_streams
            if admitted:
                self._streams += 1
        if not admitted:
            context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED,
                          f"WatchEvaluations: at most {self.max_streams} concurrent streams")

        def release() -> None:
            with self._lock:
                self._streams -= 1

        release = _Once(release)
        ended = threading.Event()
        if not context.add_callback(lambda: (ended.set(), release())):
            ended.set()
        try:
            history = self._source_call(context, self.source.history)
            seen = len(history)
            if request.include_latest and history:
                yield evaluation_to_proto(history[-1], seen - 1)
            while not ended.wait(self.poll_interval) and not self._stopped.is_set():
                if not context.is_active():
                    break
                history = self._source_call(context, self.source.history)
                if len(history) < seen:   # the history was replaced: follow the new one
                    seen = len(history)
                for i in range(seen, len(history)):
                    yield evaluation_to_proto(history[i], i)
                seen = len(history)
        finally:
            release()

    def Evaluate(self, request, context):
        if not 1 <= request.episodes <= self.max_episodes:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT,
                          f"episodes: must be between 1 and {self.max_episodes}, got {request.episodes}")
        seed = request.seed if request.HasField("seed") else None
        if seed is not None and seed < 0:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, f"seed: must be >= 0, got {seed}")
        dropout = request.comm_dropout if request.HasField("comm_dropout") else None
        if dropout is not None and not (math.isfinite(dropout) and 0.0 <= dropout <= 1.0):
            context.abort(grpc.StatusCode.INVALID_ARGUMENT,
                          f"comm_dropout: must be a probability in [0, 1], got {dropout}")
        with self._lock:
            admitted = self._evaluations < self.max_evaluations
            if admitted:
                self._evaluations += 1
        if not admitted:
            context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED,
                          f"Evaluate: at most {self.max_evaluations} evaluation(s) at a time; "
                          "try again when the running one is done")
        try:
            started = time.monotonic()
            record = self._source_call(context, self.source.evaluate, request.episodes, seed, dropout)
            seconds = time.monotonic() - started
        finally:
            with self._lock:
                self._evaluations -= 1
        return pb.EvaluateResponse(
            metrics=metrics_to_proto(record), weights_version=int(record.get("weights_version", 0)),
            updates=int(record.get("updates", 0)), episodes=int(record.get("episodes", request.episodes)),
            seed=int(record.get("seed", seed or 0)),
            comm_dropout=float(record.get("comm_dropout", dropout or 0.0)), seconds=seconds)


# ------------------------------------------------------------------------------ bearer token

def _deny_handler(handler: grpc.RpcMethodHandler, message: str) -> grpc.RpcMethodHandler:
    def deny(request_or_iterator, context):
        context.abort(grpc.StatusCode.UNAUTHENTICATED, message)

    kw = dict(request_deserializer=handler.request_deserializer,
              response_serializer=handler.response_serializer)
    if handler.unary_unary:
        return grpc.unary_unary_rpc_method_handler(deny, **kw)
    if handler.unary_stream:
        return grpc.unary_stream_rpc_method_handler(deny, **kw)
    if handler.stream_unary:
        return grpc.stream_unary_rpc_method_handler(deny, **kw)
    return grpc.stream_stream_rpc_method_handler(deny, **kw)


class BearerTokenInterceptor(grpc.ServerInterceptor):
    """Lets a call through only with metadata ``authorization: Bearer <token>`` (the health
    service excepted); UNAUTHENTICATED otherwise."""

    def __init__(self, token: str, unguarded: tuple[str, ...] = UNGUARDED_PREFIXES):
        if not token:
            raise ValueError("token: must be a non-empty string")
        self._token = token.encode()
        self._unguarded = unguarded

    def _authorized(self, metadata) -> bool:
        for key, value in metadata or ():
            if key.lower() != "authorization" or not isinstance(value, str):
                continue
            scheme, _, credential = value.strip().partition(" ")
            if scheme.lower() == "bearer" and hmac.compare_digest(credential.strip().encode(),
                                                                  self._token):
                return True
        return False

    def intercept_service(self, continuation, handler_call_details):
        handler = continuation(handler_call_details)
        if handler is None or handler_call_details.method.startswith(self._unguarded):
            return handler
        if self._authorized(handler_call_details.invocation_metadata):
            return handler
        return _deny_handler(handler, "missing or invalid bearer token "
                                      "(send metadata 'authorization: Bearer <token>')")


# ------------------------------------------------------------------------------ server

@dataclass(frozen=True)
class TlsConfig:
    """Server TLS: PEM certificate chain and private key; with ``client_ca_file`` clients must
    present a certificate signed by that CA (mutual TLS)."""

    cert_file: str | Path
    key_file: str | Path
    client_ca_file: str | Path | None = None

    def credentials(self) -> grpc.ServerCredentials:
        cert, key = Path(self.cert_file).read_bytes(), Path(self.key_file).read_bytes()
        ca = Path(self.client_ca_file).read_bytes() if self.client_ca_file else None
        return grpc.ssl_server_credentials([(key, cert)], root_certificates=ca,
                                           require_client_auth=ca is not None)


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def serve(source: EvaluationSource, host: str = "127.0.0.1", port: int = 0,
          token: str | None = None, tls: TlsConfig | tuple | None = None, max_streams: int = 8,
          max_episodes: int = 64, max_evaluations: int = 1, poll_interval: float = 0.5,
          max_workers: int | None = None) -> tuple[grpc.Server, int]:
    """Starts the query server and returns ``(server, port)`` (``port=0`` picks a free one).

    Binds ``host`` only (127.0.0.1 by default; another interface is the caller's explicit choice).
    ``tls`` is a :class:`TlsConfig` or a ``(cert_file, key_file)`` pair; ``token`` a bearer token.
    Stop it with ``server.stop(grace)``: open streams are cancelled and end.
    """
    if isinstance(tls, tuple):
        tls = TlsConfig(*tls)
    servicer = EvaluatorServicer(source, max_streams=max_streams, max_episodes=max_episodes,
                                 max_evaluations=max_evaluations, poll_interval=poll_interval)
    interceptors = [BearerTokenInterceptor(token)] if token is not None else []
    workers = max_workers or (max_streams + max_evaluations + 8)
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sagmcs-grpc"),
        interceptors=interceptors, maximum_concurrent_rpcs=4 * workers,
        options=[("grpc.so_reuseport", 0)])
    pb_grpc.add_EvaluatorServicer_to_server(servicer, server)
    health_servicer = health.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    reflection.enable_server_reflection(
        (SERVICE_NAME, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name,
         reflection.SERVICE_NAME), server)

    address = f"[{host}]:{port}" if ":" in host and not host.startswith("[") else f"{host}:{port}"
    try:
        bound = (server.add_secure_port(address, tls.credentials()) if tls is not None
                 else server.add_insecure_port(address))
    except RuntimeError as exc:
        server.stop(None)
        raise OSError(f"gRPC: cannot bind {address} ({exc})") from None
    if not bound:
        server.stop(None)
        raise OSError(f"gRPC: cannot bind {address}")
    if not _is_loopback(host) and (token is None or tls is None):
        log.warning("gRPC query API exposed on %s without %s", address,
                    " and ".join(x for x, v in (("TLS", tls), ("a bearer token", token)) if v is None))
    server.start()
    for name in ("", SERVICE_NAME):
        health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    return server, bound


__all__ = ["EvaluationSource", "RunDirSource", "EvaluatorServicer", "BearerTokenInterceptor",
           "TlsConfig", "NotReady", "serve", "SERVICE_NAME", "METRIC_NAMES"]
