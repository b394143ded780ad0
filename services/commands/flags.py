"""The service commands' flags, defined without importing Ray or gRPC, so that the ``sagmcs``
command line builds its one parser tree cheaply (``services.cli``)."""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING
from pathlib import Path

from sagmcs.cli.common import port, positive_float, positive_int

if TYPE_CHECKING:
    from services.api.grpc_server import TlsConfig


def add_security_args(parser) -> None:
    """--token (default $SAGMCS_TOKEN), --tls-cert and --tls-key for a command that serves the API
    (``sagmcs serve``, ``sagmcs train``); read them back with :func:`security_from_args`."""
    parser.add_argument("--token", default=os.environ.get("SAGMCS_TOKEN") or None,
                        help="require this bearer token on the gRPC API (default $SAGMCS_TOKEN)")
    parser.add_argument("--tls-cert", metavar="PEM", help="serve the gRPC API over TLS with this "
                        "certificate chain (with --tls-key)")
    parser.add_argument("--tls-key", metavar="PEM", help="private key of --tls-cert")
    parser.add_argument("--insecure", action="store_true", help="allow a non-loopback gRPC bind "
                        "without --token (refused otherwise)")


#: What ``--metrics-port``/``--grpc-port`` given without a number hold: "the config's port"
#: (``services.metrics_port``, ``services.grpc_port``).
CONFIG_PORT = -1


def add_distributed_train_args(p: argparse.ArgumentParser) -> None:
    """``sagmcs train``'s flags for training on Ray (refused with --serial)."""
    group = p.add_argument_group("distributed training (without --serial)")
    group.add_argument("--num-actors", type=positive_int, help="rollout actors (services.num_actors)")
    group.add_argument("--envs-per-actor", type=positive_int, help="services.envs_per_actor")
    group.add_argument("--num-shards", type=positive_int, help="replay shards (services.num_shards)")
    group.add_argument("--num-learners", type=positive_int,
                       help="learners training as one data-parallel group "
                            "(services.num_learners)")
    group.add_argument("--duration", type=positive_float,
                       help="train for this many seconds instead of --episodes")
    group.add_argument("--address", help="join a Ray cluster (auto or HOST:PORT) instead of "
                       "starting one")
    group.add_argument("--host", help="interface the metrics and gRPC API bind "
                       "(default services.bind_host)")
    group.add_argument("--metrics-port", type=port, nargs="?", const=CONFIG_PORT,
                       help="serve Prometheus metrics on this port (0: a free one; no number: "
                       "services.metrics_port) while training")
    group.add_argument("--grpc-port", type=port, nargs="?", const=CONFIG_PORT,
                       help="serve the gRPC query API on this port (0: a free one; no number: "
                       "services.grpc_port) while training")
    add_security_args(group)


#: ``sagmcs train`` flags that only distributed training reads (dest names).
DISTRIBUTED_ONLY = ("num_actors", "envs_per_actor", "num_shards", "num_learners", "duration",
                    "address", "host", "metrics_port", "grpc_port", "token", "tls_cert", "tls_key",
                    "insecure")


def add_serve_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run-dir", required=True)
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default loopback)")
    p.add_argument("--grpc-port", type=port, default=50051)
    p.add_argument("--metrics-port", type=port, default=9100)
    add_security_args(p)
    p.add_argument("--refresh", type=positive_float, default=2.0,
                   help="seconds between metric updates")


def security_from_args(args, host: str) -> tuple[str | None, TlsConfig | None]:
    """(token, TLS config or None) from :func:`add_security_args`' flags for an API bound on
    ``host``; ValueError with one line for a half-given pair, an empty token, a file that cannot be
    read, or a non-loopback ``host`` without a token (unless --insecure)."""
    from services.api.grpc_server import TlsConfig, is_loopback
    if args.token is not None and not args.token.strip():
        raise ValueError("--token: must not be empty")
    if not is_loopback(host) and args.token is None and not args.insecure:
        raise ValueError(f"the gRPC API would listen on {host} without a bearer token: give "
                         f"--token (or $SAGMCS_TOKEN), or --insecure to allow it")
    if (args.tls_cert is None) != (args.tls_key is None):
        raise ValueError("--tls-cert and --tls-key: give both or neither")
    if args.tls_cert is None:
        return args.token, None
    for flag, path in (("--tls-cert", args.tls_cert), ("--tls-key", args.tls_key)):
        try:
            Path(path).read_bytes()
        except OSError as exc:
            raise ValueError(f"{flag}: cannot read {path} ({exc.strerror or exc})") from None
    check_tls_pair(args.tls_cert, args.tls_key)
    return args.token, TlsConfig(args.tls_cert, args.tls_key)


def _ssl_reason(exc: Exception) -> str:
    return getattr(exc, "reason", None) or str(exc).splitlines()[0] or type(exc).__name__


def check_tls_pair(cert: str, key: str) -> None:
    """ValueError with one line unless ``cert`` is a PEM certificate chain and ``key`` its
    unencrypted PEM private key, checked with Python's ssl module before any server starts (gRPC
    would only find out at bind time, after Ray started, and say "cannot bind")."""
    import ssl
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:                                       # a key that needs a password: refused, no prompt
        context.load_cert_chain(cert, key, password=lambda: b"")
    except (ssl.SSLError, ValueError) as exc:
        raise ValueError(f"--tls-cert/--tls-key: {cert} and {key} are not a PEM certificate "
                         f"chain and its unencrypted private key ({_ssl_reason(exc)})") from None


def check_tls_ca(path: str) -> None:
    """ValueError with one line unless ``path`` holds PEM CA certificates."""
    import ssl
    try:
        ssl.create_default_context(cafile=path)
    except (ssl.SSLError, ValueError) as exc:
        raise ValueError(f"--tls-ca: {path} holds no PEM CA certificate "
                         f"({_ssl_reason(exc)})") from None


__all__ = ["CONFIG_PORT", "add_security_args", "add_distributed_train_args", "add_serve_args", "DISTRIBUTED_ONLY",
           "check_tls_ca", "check_tls_pair", "security_from_args"]
