"""The ``sagmcs`` command line. Bad input exits with status 2 and one line naming the problem."""

from __future__ import annotations

import argparse
import json
import sys

from sagmcs.config import PRESETS, Config, ConfigError, config_hash, load_config


class UsageError(Exception):
    """Bad user input found after argument parsing; reported as one line, exit status 2."""


# ------------------------------------------------------------------------------------ helpers

def _config(args) -> Config:
    return load_config(args.config or args.preset, args.set or [])


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="paper", help=f"one of {', '.join(PRESETS)} (default paper)")
    p.add_argument("--config", help="YAML or JSON config file (overrides --preset)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config field, e.g. --set env.num_uavs=10 (repeatable)")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _int_list(text: str) -> list[int]:
    return [_positive_int(part) for part in text.split(",") if part.strip()]


def _console(stderr: bool = False):
    from rich.console import Console
    stream = sys.stderr if stderr else sys.stdout
    return Console(stderr=stderr, width=None if stream.isatty() else 120)


def _metrics_table(title: str, rows: list[tuple[str, dict]]):
    from rich.table import Table
    from sagmcs.env.metrics import METRIC_NAMES
    table = Table(title=title)
    table.add_column("")
    for name in METRIC_NAMES:
        table.add_column(name, justify="right")
    for label, summary in rows:
        table.add_row(label, *(f"{summary[k]['mean']:.3f} ± {summary[k]['std']:.3f}"
                               for k in METRIC_NAMES))
    return table


# ------------------------------------------------------------------------------------ commands

def cmd_env_rollout(args) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from sagmcs.env.metrics import summarize
    from sagmcs.policies import make_policy
    from sagmcs.rollout import evaluate_policy

    cfg = _config(args)
    if args.dropout is not None:
        cfg = load_config(cfg, [f"env.comm_dropout={args.dropout}"])
    recorders = []

    def record_first_env(env):
        from sagmcs.env.render import EpisodeRecorder
        recorders.append(EpisodeRecorder(env))
        return recorders[-1]
    total = args.episodes * cfg.env.episode_length
    with Progress(TextColumn("[bold]rollout[/] {task.description}"), BarColumn(),
                  TextColumn("{task.completed}/{task.total} env steps"), TimeRemainingColumn(),
                  console=_console(stderr=True), transient=True, disable=args.json) as progress:
        task = progress.add_task(f"{args.policy} on {cfg.preset}", total=total)
        results = evaluate_policy(cfg, lambda env: make_policy(args.policy, env, seed=args.seed),
                                  args.episodes, seed=args.seed,
                                  recorder_factory=record_first_env if args.render else None,
                                  on_step=lambda n: progress.advance(task, n))
    summary = summarize(results)
    if recorders:
        recorders[0].save(args.render)
    if args.json:
        print(json.dumps({"preset": cfg.preset, "policy": args.policy, "episodes": args.episodes,
                          "seed": args.seed, "comm_dropout": cfg.env.comm_dropout,
                          "config_hash": config_hash(cfg), "metrics": summary,
                          "render": args.render}))
    else:
        console = _console()
        console.print(_metrics_table(
            f"{args.policy} policy, preset {cfg.preset}, {args.episodes} episodes, "
            f"comm dropout {cfg.env.comm_dropout:g}", [(args.policy, summary)]))
        if args.render:
            console.print(f"episode rendered to {args.render}")
    return 0


def cmd_bench_env(args) -> int:
    from sagmcs.bench import bench_env, machine_info, pin_to_one_core

    cfg = _config(args)
    cpu = pin_to_one_core()
    runs = [bench_env(cfg, e, episodes=args.episodes) for e in args.num_envs]
    best = max(runs, key=lambda r: r["env_steps_per_s"])
    report = {"preset": cfg.preset, "pinned_cpu": cpu, **machine_info(),
              "env_steps_per_s": best["env_steps_per_s"],
              "agent_steps_per_s": best["agent_steps_per_s"], "num_envs": best["num_envs"],
              "runs": runs}
    if args.json:
        print(json.dumps(report))
        return 0
    from rich.table import Table
    table = Table(title=f"env benchmark, preset {cfg.preset}, one core ({report['cpu']}, "
                        f"commit {report['commit']})")
    for col in ("num envs", "env steps/s", "agent steps/s", "seconds"):
        table.add_column(col, justify="right")
    for r in runs:
        table.add_row(str(r["num_envs"]), f"{r['env_steps_per_s']:,.0f}",
                      f"{r['agent_steps_per_s']:,.0f}", f"{r['seconds']:.2f}")
    _console().print(table)
    return 0


def cmd_config_show(args) -> int:
    cfg = _config(args)
    print(json.dumps({"config_hash": config_hash(cfg), **cfg.to_dict()}, indent=2))
    return 0


# ------------------------------------------------------------------------------------ parser

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sagmcs", description="SAG-MCS simulator and ms-SDRGN training")
    sub = parser.add_subparsers(dest="command", required=True)

    env = sub.add_parser("env", help="run the environment").add_subparsers(dest="env_command",
                                                                           required=True)
    p = env.add_parser("rollout", help="roll out a reference policy and print the metrics")
    _add_config_args(p)
    p.add_argument("--policy", choices=["random", "greedy"], default="greedy")
    p.add_argument("--episodes", type=_positive_int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dropout", type=float, help="communication dropout probability in [0, 1]")
    p.add_argument("--render", metavar="OUT.gif", help="write env 0 of the first batch as a GIF")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_env_rollout)

    bench = sub.add_parser("bench", help="benchmarks").add_subparsers(dest="bench_command",
                                                                      required=True)
    p = bench.add_parser("env", help="env steps/s with all observations, on one core")
    _add_config_args(p)
    p.add_argument("--num-envs", type=_int_list, default=[64], help="E, or a list like 16,64,256")
    p.add_argument("--episodes", type=_positive_int, default=3, help="timed episodes per E")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_env)

    cfg = sub.add_parser("config", help="configs").add_subparsers(dest="config_command",
                                                                  required=True)
    p = cfg.add_parser("show", help="print the resolved config as JSON")
    _add_config_args(p)
    p.set_defaults(func=cmd_config_show)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, UsageError) as exc:
        print(f"sagmcs: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        # Invalid input detected by the env or policies (shapes, seeds, start cells …).
        print(f"sagmcs: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sagmcs: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
