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
import logging
import math
import threading
import time
from concurrent import futures
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from services.api.v1 import evaluator_pb2 as pb
from services.api.v1 import evaluator_pb2_grpc as pb_grpc

log = logging.getLogger(__name__)
from services.api.convert import (DIAGNOSTIC_NAMES, METRIC_NAMES,  # noqa: F401
                                  diagnostics_to_proto, evaluation_to_proto, metrics_to_proto,
                                  status_to_proto)
from services.api.run_source import EvaluationSource, NotReady, RunDirSource  # noqa: F401

#: Full name of the query service, as reflection and the health service know it.
SERVICE_NAME = pb.DESCRIPTOR.services_by_name["Evaluator"].full_name
#: Methods a bearer token does not guard (liveness probes must work without it).
UNGUARDED_PREFIXES = ("/grpc.health.v1.Health/",)
#: Most evaluations one ListEvaluations answer holds.
MAX_LIST = 10_000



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
        if seed is not None:
            from sagmcs.seeds import check_eval_seed, eval_batches
            try:                               # held out: below the training worlds' seeds
                check_eval_seed(seed, eval_batches(request.episodes))
            except ValueError as exc:
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(exc))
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
            comm_dropout=float(record.get("comm_dropout", dropout or 0.0)), seconds=seconds,
            diagnostics=diagnostics_to_proto(record))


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


def is_loopback(host: str) -> bool:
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
    if not is_loopback(host) and (token is None or tls is None):
        log.warning("gRPC query API exposed on %s without %s", address,
                    " and ".join(x for x, v in (("TLS", tls), ("a bearer token", token)) if v is None))
    server.start()
    for name in ("", SERVICE_NAME):
        health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    return server, bound


__all__ = ["EvaluationSource", "RunDirSource", "EvaluatorServicer", "BearerTokenInterceptor",
           "TlsConfig", "NotReady", "serve", "is_loopback", "SERVICE_NAME", "METRIC_NAMES",
           "DIAGNOSTIC_NAMES"]
