"""The ``sagmcs`` command line. Bad input exits with status 2 and one line naming the problem;
an OS error while running (a full disk …) with status 1 and one line."""

from __future__ import annotations

import argparse
import sys

from sagmcs.cli import (bench_commands, compare_commands, env_commands, experiment_commands,
                        train_commands)
from sagmcs.cli.common import OneLineParser, UsageError, add_config_args, gif_file, positive_int
from sagmcs.config import ConfigError


def build_parser(extend=None) -> argparse.ArgumentParser:
    """The command tree. ``extend(sub, parsers)`` adds to it (the service layer's ``serve``,
    ``query``, ``bench system``, distributed ``train`` and ``experiment run``); ``parsers`` maps
    "train", "bench" (a subparsers object) and "experiment run" to what it may extend."""
    parser = OneLineParser(
        prog="sagmcs", description="SAG-MCS simulator and ms-SDRGN training",
        epilog=None if extend else "service commands (the installed console script): sagmcs "
               "serve, sagmcs query, distributed sagmcs train, sagmcs experiment run")
    sub = parser.add_subparsers(dest="command", required=True)

    env = sub.add_parser("env", help="run the environment").add_subparsers(dest="env_command",
                                                                           required=True)
    p = env.add_parser("rollout", help="roll out a reference policy and print the metrics")
    add_config_args(p)
    p.add_argument("--policy", choices=["random", "greedy"], default="greedy")
    p.add_argument("--episodes", type=positive_int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dropout", type=float, help="communication dropout probability in [0, 1]")
    p.add_argument("--render", metavar="OUT.gif", type=gif_file, help="write env 0 of the first batch as a GIF")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=env_commands.cmd_env_rollout)

    bench = sub.add_parser("bench", help="benchmarks").add_subparsers(dest="bench_command",
                                                                      required=True)
    bench_commands.add_parsers(bench)

    cfg = sub.add_parser("config", help="configs").add_subparsers(dest="config_command",
                                                                  required=True)
    p = cfg.add_parser("show", help="print the resolved config as JSON")
    add_config_args(p)
    p.set_defaults(func=env_commands.cmd_config_show)

    parsers = {"bench": bench, **train_commands.add_parsers(sub),
               **experiment_commands.add_parsers(sub)}
    compare_commands.add_parsers(sub)
    if extend is not None:
        extend(sub, parsers)
    return parser


def main(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> int:
    args = (parser or build_parser()).parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, UsageError) as exc:
        print(f"sagmcs: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        # Invalid input detected by the env or policies (shapes, seeds, start cells …).
        print(f"sagmcs: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    except OSError as exc:
        # A file became unwritable while running (a full disk …); checkpoints are written
        # atomically, so the previous one is kept.
        print(f"sagmcs: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("sagmcs: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
