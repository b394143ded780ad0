"""``sagmcs serve``: expose a run directory (a serial run, live or finished) over gRPC and on a
Prometheus endpoint. The Ray evaluator will use the same server and exporter.

    sagmcs serve --run-dir runs/tiny --grpc-port 50051 --metrics-port 9100
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from services.api.grpc_server import serve
from services.api.ports import check_port_free
from services.commands.flags import add_serve_args, security_from_args
from services.api.run_source import RunDirSource
from services.api.metrics import MetricsExporter


def refresh_metrics(exporter: MetricsExporter, source: RunDirSource) -> None:
    """Latest evaluation and training counters of the run into the exporter."""
    from sagmcs.train.rundir import read_jsonl
    history = source.history()
    if history:
        exporter.update_from_evaluation(history[-1])
    rows = read_jsonl(source.run.training_file)
    if rows:
        exporter.update_from_training({**rows[-1], "weights_version": rows[-1].get("updates")})


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sagmcs serve", description=__doc__.splitlines()[0])
    add_serve_args(parser)
    return parser


def main(argv: list[str]) -> int:
    return run(build_parser().parse_args(argv))


def run(args) -> int:
    """``sagmcs serve`` with parsed arguments."""
    try:
        token, tls = security_from_args(args, args.host)
    except ValueError as exc:
        print(f"sagmcs serve: error: {exc}", file=sys.stderr)
        return 2
    config = os.path.join(args.run_dir, "config.json")
    if not os.path.isfile(config):
        print(f"sagmcs serve: error: --run-dir: {args.run_dir} holds no run (no config.json)",
              file=sys.stderr)
        return 2
    import json

    from sagmcs.config import ConfigError, config_from_dict
    try:                # the run's world (read as the source reads it): what Evaluate plays
        with open(config) as f:
            data = json.load(f)
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
        config_from_dict(data, stored=True)
    except (ValueError, TypeError, AttributeError, ConfigError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"sagmcs serve: error: --run-dir: {config} is not a run's config ({reason})",
              file=sys.stderr)
        return 2
    source = RunDirSource(args.run_dir)
    exporter = MetricsExporter()
    try:
        for what, port in (("gRPC", args.grpc_port), ("metrics", args.metrics_port)):
            check_port_free(what, args.host, port)      # gRPC would log its own lines first
        server, grpc_port = serve(source, host=args.host, port=args.grpc_port, token=token, tls=tls)
        metrics_port = exporter.start_http(host=args.host, port=args.metrics_port)
    except OSError as exc:
        print(f"sagmcs serve: error: {exc}", file=sys.stderr)   # "…: cannot bind host:port (…)"
        return 2
    print(f"serving {args.run_dir}: gRPC {args.host}:{grpc_port}, "
          f"metrics http://{args.host}:{metrics_port}/metrics", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.is_set():
            refresh_metrics(exporter, source)
            stop.wait(args.refresh)
    except KeyboardInterrupt:
        pass
    server.stop(1.0)
    exporter.stop_http()
    return 0
