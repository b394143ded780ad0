"""The ``sagmcs`` console script: one parser tree, the simulator's commands (``sagmcs.cli``) with
the service commands added. Ray and gRPC are imported only by the commands that run them.

    sagmcs train --preset tiny                        # distributed, on Ray (services.commands.train)
    sagmcs train --serial --preset tiny               # one process (sagmcs.train.serial)
    sagmcs serve --run-dir runs/tiny                  # gRPC API + metrics (services.commands.serve)
    sagmcs query status --target 127.0.0.1:50051      # gRPC client (services.commands.query)
    sagmcs experiment run table1 --preset small       # a study's grid on Ray (services.run.experiment)
    sagmcs env rollout --preset paper                 # the simulator alone
"""

from __future__ import annotations

import argparse
import sys

from services.commands.flags import DISTRIBUTED_ONLY, add_distributed_train_args, add_serve_args


def build_parser() -> argparse.ArgumentParser:
    from sagmcs.cli import build_parser as simulator_parser
    return simulator_parser(extend=_add_service_commands)


def _add_service_commands(sub, parsers: dict[str, argparse.ArgumentParser]) -> None:
    from services.commands.query_args import DESCRIPTION, add_query_commands
    train = parsers["train"]
    add_distributed_train_args(train)
    train.set_defaults(func=_train)

    p = sub.add_parser("serve", help="serve a run directory's gRPC API and metrics",
                       description="Serve a run directory over gRPC and Prometheus.")
    add_serve_args(p)
    p.set_defaults(func=_serve)

    p = sub.add_parser("query", help="query a running service over gRPC", description=DESCRIPTION)
    add_query_commands(p)
    p.set_defaults(func=_query)

    p = parsers["bench"].add_parser("system", help="env steps/s: serial against Ray actors")
    from services.bench.system import add_arguments
    add_arguments(p)
    p.set_defaults(func=_bench_system)

    p = parsers["bench"].add_parser("soak", help="component memory over a long distributed run")
    from services.bench.soak import add_arguments as add_soak_arguments
    add_soak_arguments(p)
    p.set_defaults(func=_bench_soak)

    parsers["experiment run"].set_defaults(func=_experiment_run)


def _train(args) -> int:
    from sagmcs.cli.common import UsageError
    if args.duration is not None and args.episodes is not None:
        raise UsageError("--duration and --episodes: give one or the other")
    if args.serial:
        given = [d for d in DISTRIBUTED_ONLY if getattr(args, d) not in (None, False)]
        if given:
            raise UsageError(f"--{given[0].replace('_', '-')}: only for distributed training "
                             "(drop --serial)")
        from sagmcs.cli.train_commands import cmd_train
        return cmd_train(args)
    from services.commands.train import run_from_args
    return run_from_args(args)


def _serve(args) -> int:
    from services.commands.serve import run
    return run(args)


def _query(args) -> int:
    from services.commands.query import QueryError, run
    try:
        return run(args)
    except QueryError as exc:
        print(f"sagmcs query: error: {exc}", file=sys.stderr)
        return exc.status


def _bench_system(args) -> int:
    from services.bench.system import run
    return run(args)


def _bench_soak(args) -> int:
    from services.bench.soak import run
    return run(args)


def _experiment_run(args) -> int:
    from services.commands.experiment import cmd_experiment_run
    return cmd_experiment_run(args)


def main(argv: list[str] | None = None) -> int:
    from sagmcs.cli import main as simulator_main
    from services.commands.query_args import QueryError
    try:
        return simulator_main(argv, parser=build_parser())
    except QueryError as exc:              # a bad `sagmcs query …` flag: one line, exit 2
        print(f"sagmcs query: error: {exc}", file=sys.stderr)
        return exc.status


if __name__ == "__main__":
    sys.exit(main())
