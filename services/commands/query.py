"""``sagmcs query``: the command-line client of the gRPC query API.

    python -m services.commands.query status   --target 127.0.0.1:50051 [--json]
    python -m services.commands.query latest   --target 127.0.0.1:50051
    python -m services.commands.query history  --target 127.0.0.1:50051 [--since-updates N] [--limit N]
    python -m services.commands.query watch    --target 127.0.0.1:50051 [--count N] [--include-latest]
    python -m services.commands.query evaluate --target 127.0.0.1:50051 --episodes 8 [--seed S] [--dropout P]

Tables show the metrics and, below them, the behaviour diagnostics (drained share, station visits,
collisions, mean reward terms); ``--json`` has both, flat, as in ``evaluations.jsonl``.
Common options: ``--json`` (one JSON object; ``watch`` prints one per line), ``--token T`` (or
``$SAGMCS_TOKEN``), ``--tls`` / ``--tls-ca FILE``, ``--timeout SECONDS``.
Exit status: 0 done, 1 one line when the server cannot be reached or answers with an error,
2 one line for bad arguments (also when the server answers INVALID_ARGUMENT).
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any

import grpc

from services.api.v1 import evaluator_pb2 as pb
from services.api.convert import (COUNTER_NAMES, DIAGNOSTIC_NAMES, METRIC_NAMES,  # noqa: F401
                                  evaluate_dict, evaluation_dict, status_dict)
from services.api.v1 import evaluator_pb2_grpc as pb_grpc
from services.commands.query_args import (DEFAULT_TIMEOUT_S, EVALUATE_TIMEOUT_S, PROG, QueryError,  # noqa: F401
                                 build_parser)

#: Column titles of the diagnostics in the tables (reward terms: their mean per UAV-step).
DIAGNOSTIC_TITLES = {"drained_share": "drained", "station_visits": "station visits",
                     "collisions": "collisions", "r_self": "r_self", "r_swarm": "r_swarm",
                     "r_charge": "r_charge", "r_energy": "r_energy", "shaping": "shaping"}
#: What a diagnostic counts, as the tables say it.
DIAGNOSTIC_UNITS = {"drained_share": "share of UAV-steps begun with an empty battery",
                    "station_visits": "per UAV-episode", "collisions": "per UAV-episode",
                    **{k: "reward term per UAV-step" for k in ("r_self", "r_swarm", "r_charge",
                                                               "r_energy", "shaping")}}
DIAGNOSTICS_NOTE = ("drained: UAV-steps begun with an empty battery; station visits, collisions: "
                    "per UAV-episode; r_*, shaping: per UAV-step")


# ------------------------------------------------------------------------------ output

def _console():
    from rich.console import Console
    return Console(width=None if sys.stdout.isatty() else 120)


def _fmt(m: dict[str, float]) -> str:
    return f"{m['mean']:.3f} ± {m['std']:.3f}"


def _fmt_diagnostic(name: str, value: float, signed: bool = True) -> str:
    if name == "drained_share":
        return f"{100 * value:.1f}%"
    if name in ("station_visits", "collisions"):
        return f"{value:.2f}"
    return f"{value:+.4f}" if signed else f"{value:.4f}"


def _evaluations_table(title: str, rows: list[dict[str, Any]]):
    from rich.table import Table
    table = Table(title=title)
    for col in ("#", "updates", "version", "env steps"):
        table.add_column(col, justify="right")
    for name in METRIC_NAMES:
        table.add_column(name, justify="right")
    for r in rows:
        table.add_row(str(r["index"]), str(r["updates"]), str(r["weights_version"]), str(r["step"]),
                      *(_fmt(r[k]) for k in METRIC_NAMES))
    return table


def _diagnostics_table(rows: list[dict[str, Any]]):
    """The means of the diagnostics, one row per evaluation (their std is in --json)."""
    from rich.table import Table
    table = Table(title="behaviour diagnostics (means)", caption=DIAGNOSTICS_NOTE)
    for col in ("#", "updates", *(DIAGNOSTIC_TITLES.get(k, k) for k in DIAGNOSTIC_NAMES)):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(str(r["index"]), str(r["updates"]),
                      *(_fmt_diagnostic(k, r[k]["mean"]) for k in DIAGNOSTIC_NAMES))
    return table


def _print_evaluations(title: str, rows: list[dict[str, Any]]) -> None:
    con = _console()
    con.print(_evaluations_table(title, rows))
    if rows:
        con.print(_diagnostics_table(rows))


def _print_status(d: dict[str, Any]) -> None:
    from rich.table import Table
    con = _console()
    counters = Table(title="training status" + (f" — {d['run_dir']}" if d["run_dir"] else ""))
    for k in COUNTER_NAMES:
        counters.add_column(k.replace("_", " "), justify="right")
    counters.add_row(*(str(d["counters"][k]) for k in COUNTER_NAMES))
    con.print(counters)
    if d["components"]:
        comps = Table(title="components")
        for col, justify in (("name", "left"), ("role", "left"), ("state", "left"),
                             ("pid", "right"), ("restarts", "right")):
            comps.add_column(col, justify=justify)
        for c in d["components"]:
            role = RANK_ROLE if "-rank" in c["name"] else ROLES.get(c["name"].split("-")[0], "")
            comps.add_row(c["name"], role, c["state"],
                          str(c["pid"] or "-"), str(c["restarts"]))
        con.print(comps)


#: What each component of ``query status`` does (by name, without its index).
ROLES = {"api": "answers these queries (gRPC), evaluates on request",
         "evaluator": "scores the learner's weights on schedule",
         "learner": "soft-Q updates, publishes weights", "shard": "replay shard",
         "rollout": "acts in its envs"}
RANK_ROLE = "another rank of the learner group: its share of each batch, gradients averaged"


def _print_evaluate(d: dict[str, Any]) -> None:
    from rich.table import Table
    table = Table(title=f"evaluation of weights version {d['weights_version']} "
                        f"({d['episodes']} episodes, seed {d['seed']}, dropout "
                        f"{d['comm_dropout']:g}, {d['seconds']:.1f} s)")
    for name in METRIC_NAMES:
        table.add_column(name, justify="right")
    table.add_row(*(_fmt(d[k]) for k in METRIC_NAMES))
    diagnostics = Table(title="behaviour diagnostics")
    for col, justify in (("diagnostic", "left"), ("mean", "right"), ("std", "right"),
                         ("unit", "left")):
        diagnostics.add_column(col, justify=justify)
    for name in DIAGNOSTIC_NAMES:
        diagnostics.add_row(DIAGNOSTIC_TITLES.get(name, name),
                            _fmt_diagnostic(name, d[name]["mean"]),
                            _fmt_diagnostic(name, d[name]["std"], signed=False),
                            DIAGNOSTIC_UNITS.get(name, ""))
    con = _console()
    con.print(table)
    con.print(diagnostics)


def _print_json(obj: Any) -> None:
    print(json.dumps(obj), flush=True)


# ------------------------------------------------------------------------------ calls

def _channel(args) -> grpc.Channel:
    options = [("grpc.enable_retries", 0)]
    if args.tls or args.tls_ca:
        from services.commands.flags import check_tls_ca
        try:
            roots = open(args.tls_ca, "rb").read() if args.tls_ca else None
        except OSError as exc:
            raise QueryError(f"--tls-ca: cannot read {args.tls_ca} ({exc.strerror})", status=2)
        try:
            if args.tls_ca:
                check_tls_ca(args.tls_ca)
        except ValueError as exc:
            raise QueryError(str(exc), status=2) from None
        return grpc.secure_channel(args.target, grpc.ssl_channel_credentials(roots), options)
    return grpc.insecure_channel(args.target, options)


def _rpc_error(exc: grpc.RpcError, target: str) -> QueryError:
    code = exc.code() if hasattr(exc, "code") else grpc.StatusCode.UNKNOWN
    detail = (exc.details() if hasattr(exc, "details") else "") or ""
    detail = detail.strip().splitlines()[0] if detail.strip() else code.name
    if code == grpc.StatusCode.INVALID_ARGUMENT:
        return QueryError(detail, status=2)
    if code == grpc.StatusCode.DEADLINE_EXCEEDED:
        return QueryError(f"no answer from {target} within the deadline (--timeout; "
                          f"deadline_exceeded: {detail})")
    if code == grpc.StatusCode.UNAVAILABLE:
        return QueryError(f"cannot reach {target} (unavailable: {detail})")
    return QueryError(f"{code.name.lower()}: {detail}")


def run(args) -> int:
    token = args.token if args.token is not None else os.environ.get("SAGMCS_TOKEN") or None
    metadata = (("authorization", f"Bearer {token}"),) if token else ()
    cmd = args.query_command
    timeout = args.timeout or (EVALUATE_TIMEOUT_S if cmd == "evaluate" else DEFAULT_TIMEOUT_S)
    channel = _channel(args)
    stub = pb_grpc.EvaluatorStub(channel)
    call = None
    try:
        if cmd == "status":
            d = status_dict(stub.GetStatus(pb.GetStatusRequest(), timeout=timeout, metadata=metadata))
            _print_json(d) if args.json else _print_status(d)
        elif cmd == "latest":
            d = evaluation_dict(stub.GetLatestEvaluation(pb.GetLatestEvaluationRequest(),
                                                         timeout=timeout, metadata=metadata))
            _print_json(d) if args.json else _print_evaluations("latest evaluation", [d])
        elif cmd == "history":
            req = pb.ListEvaluationsRequest(limit=args.limit)
            if args.since_updates is not None:
                req.since_updates = args.since_updates
            resp = stub.ListEvaluations(req, timeout=timeout, metadata=metadata)
            rows = [evaluation_dict(e) for e in resp.evaluations]
            if args.json:
                _print_json({"total": resp.total, "evaluations": rows})
            else:
                _print_evaluations(f"evaluations ({len(rows)} of {resp.total})", rows)
        elif cmd == "evaluate":
            req = pb.EvaluateRequest(episodes=args.episodes)
            if args.seed is not None:
                req.seed = args.seed
            if args.dropout is not None:
                req.comm_dropout = args.dropout
            d = evaluate_dict(stub.Evaluate(req, timeout=timeout, metadata=metadata))
            _print_json(d) if args.json else _print_evaluate(d)
        elif cmd == "watch":
            try:
                grpc.channel_ready_future(channel).result(timeout=timeout)
            except grpc.FutureTimeoutError:
                raise QueryError(f"cannot reach {args.target} (no connection within {timeout:g} s)")
            call = stub.WatchEvaluations(pb.WatchEvaluationsRequest(
                include_latest=args.include_latest), metadata=metadata)
            # a finished run (sagmcs serve) may never send one: say that we wait, on stderr
            print(f"watching {args.target} for {'the latest and ' if args.include_latest else ''}"
                  "new evaluations (Ctrl-C to stop)", file=sys.stderr, flush=True)
            received = 0
            for e in call:
                d = evaluation_dict(e)
                if args.json:
                    _print_json(d)
                else:
                    print(f"#{d['index']} updates {d['updates']} version {d['weights_version']}: "
                          + ", ".join(f"{k} {_fmt(d[k])}" for k in METRIC_NAMES) + "; "
                          + ", ".join(f"{DIAGNOSTIC_TITLES[k]} {_fmt_diagnostic(k, d[k]['mean'])}"
                                      for k in ("drained_share", "station_visits", "collisions")),
                          flush=True)
                received += 1
                if args.count is not None and received >= args.count:
                    break
        return 0
    except grpc.RpcError as exc:
        raise _rpc_error(exc, args.target) from None
    finally:
        if call is not None:
            call.cancel()
        channel.close()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sagmcs query …`` (``argv`` without the leading "query")."""
    try:
        args = build_parser().parse_args(argv)
        return run(args)
    except QueryError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return exc.status
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
