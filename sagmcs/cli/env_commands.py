"""``sagmcs env …`` and ``sagmcs config show``."""

from __future__ import annotations

import json

from sagmcs.cli.common import config_from_args, console, metrics_table
from sagmcs.config import config_hash, load_config


def cmd_env_rollout(args) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from sagmcs.env.metrics import summarize
    from sagmcs.policies import make_policy
    from sagmcs.rollout import evaluate_policy

    cfg = config_from_args(args)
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
                  console=console(stderr=True), transient=True, disable=args.json) as progress:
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
        out = console()
        out.print(metrics_table(
            f"{args.policy} policy, preset {cfg.preset}, {args.episodes} episodes, "
            f"comm dropout {cfg.env.comm_dropout:g}", [(args.policy, summary)]))
        if args.render:
            out.print(f"episode rendered to {args.render}")
    return 0


def cmd_config_show(args) -> int:
    cfg = config_from_args(args)
    print(json.dumps({"config_hash": config_hash(cfg), **cfg.to_dict()}, indent=2))
    return 0


