"""The arguments of ``sagmcs query`` (no gRPC here: the ``sagmcs`` command line builds its one
parser tree from this module without importing the client)."""

from __future__ import annotations

import argparse

PROG = "sagmcs query"
DESCRIPTION = "Query a running SAG-MCS training service over gRPC."
#: Deadline of an on-demand evaluation when --timeout is not given.
EVALUATE_TIMEOUT_S = 600.0
DEFAULT_TIMEOUT_S = 10.0
#: Largest values of the request fields (int32, int64).
INT32_MAX, INT64_MAX = 2**31 - 1, 2**63 - 1


class QueryError(Exception):
    """A failure reported as one line; ``status`` is the exit status."""

    def __init__(self, message: str, status: int = 1):
        super().__init__(message)
        self.status = status


class _Parser(argparse.ArgumentParser):
    """Bad arguments: one line and exit status 2 (no usage block)."""

    def error(self, message: str):
        raise QueryError(message, status=2)


# ------------------------------------------------------------------------------ arguments

def _target(text: str) -> str:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return text


def _positive(text: str) -> int:
    # sagmcs.cli.common.positive_int's twin: importing sagmcs.cli would pull torch into the client
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _integer(low: int, high: int):
    """An integer in [low, high], at most the range of the request field it fills, so that no
    value overflows the wire type."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected an integer in [{low}, {high}], got {value}")
        return value
    return parse


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not 0 < value <= 86400:
        raise argparse.ArgumentTypeError(f"expected seconds in (0, 86400], got {text}")
    return value


def add_query_commands(parser: argparse.ArgumentParser) -> None:
    """The subcommands status, latest, history, watch and evaluate under ``parser``."""
    common = _Parser(add_help=False)
    common.add_argument("--target", required=True, type=_target, metavar="HOST:PORT",
                        help="address of the query server")
    common.add_argument("--json", action="store_true", help="print JSON instead of tables")
    common.add_argument("--token", default=None,
                        help="bearer token (default: $SAGMCS_TOKEN, if set)")
    common.add_argument("--tls", action="store_true", help="use TLS with the system's roots")
    common.add_argument("--tls-ca", metavar="PEM", help="use TLS, trusting this CA certificate")
    common.add_argument("--timeout", type=_seconds, metavar="SECONDS",
                        help=f"deadline of the call (default {DEFAULT_TIMEOUT_S:g}, "
                             f"{EVALUATE_TIMEOUT_S:g} for evaluate; for watch: of connecting)")

    sub = parser.add_subparsers(dest="query_command", required=True, parser_class=_Parser)
    sub.add_parser("status", parents=[common], help="counters, versions and components")
    sub.add_parser("latest", parents=[common], help="the latest evaluation")
    p = sub.add_parser("history", parents=[common], help="the evaluation history")
    p.add_argument("--since-updates", type=_integer(0, INT64_MAX), metavar="N",
                   help="only evaluations made at or after N learner updates")
    p.add_argument("--limit", type=_integer(0, INT32_MAX), default=0, metavar="N",
                   help="only the N most recent")
    p = sub.add_parser("watch", parents=[common], help="print evaluations as they arrive")
    p.add_argument("--count", type=_positive, metavar="N", help="stop after N evaluations")
    p.add_argument("--include-latest", action="store_true",
                   help="print the latest existing evaluation first")
    p = sub.add_parser("evaluate", parents=[common], help="evaluate the current policy now")
    # the server judges episodes, seed and dropout; the client only keeps them on the wire
    p.add_argument("--episodes", type=_integer(-INT32_MAX - 1, INT32_MAX), default=8,
                   help="episodes to run (default 8)")
    p.add_argument("--seed", type=_integer(-INT64_MAX - 1, INT64_MAX),
                   help="seed (default: the run's eval.seed)")
    p.add_argument("--dropout", type=float, help="comm dropout in [0, 1] (default: the run's)")


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    parser = _Parser(prog=prog, description=DESCRIPTION)
    add_query_commands(parser)
    return parser


__all__ = ["QueryError", "add_query_commands", "build_parser", "PROG"]
