"""Probing the ports a run serves on before anything starts (no Ray, no gRPC imported)."""

from __future__ import annotations

import os
import socket


def check_port_free(what: str, host: str, port: int | None) -> None:
    """OSError "{what}: cannot bind host:port (Address already in use)" when a fixed ``port``
    (not None, not 0: any free one) is taken on ``host``, probed as the servers bind (with
    SO_REUSEADDR; a bracketed IPv6 host too), before anything starts."""
    if not port:
        return
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        socket.create_server((host.strip("[]"), port), family=family).close()
    except OSError as exc:
        why = os.strerror(exc.errno) if exc.errno else str(exc)
        raise OSError(f"{what}: cannot bind {host}:{port} ({why})") from None
