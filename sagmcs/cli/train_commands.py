"""``sagmcs train``, ``sagmcs evaluate``, ``sagmcs render`` and ``sagmcs plot``."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

from sagmcs.cli.common import (UsageError, config_from_args, console, dropout_list, gif_file,
                               metrics_table, png_file, stop_on_signals, training_bar)
from sagmcs.config import Config, load_config


def _reference_rows(cfg: Config, episodes: int, seed: int, dropout=None):
    from sagmcs.env.metrics import summarize
    from sagmcs.policies import make_policy
    from sagmcs.rollout import evaluate_policy
    return [(name, summarize(evaluate_policy(cfg, lambda env, n=name: make_policy(n, env, seed=seed),
                                             episodes, seed=seed, dropout=dropout)))
            for name in ("random", "greedy")]


def cmd_train(args) -> int:
    from sagmcs.config import with_episodes
    if not args.serial:
        raise UsageError("train: the distributed Ray trainer lives in the service layer; run the "
                         "installed `sagmcs` console script (or `python -m sagmcs`), or pass "
                         "--serial")
    if args.resume and not args.run_dir:
        raise UsageError("--resume: give --run-dir, the run directory to continue")
    cfg = with_episodes(config_from_args(args), args.episodes)     # bad input before torch

    import torch

    from sagmcs.learning.learner import check_precision
    from sagmcs.train.serial import train_serial
    from sagmcs.train.threads import training_threads
    check_precision(cfg)
    torch.set_num_threads(training_threads(args.threads))
    run_dir = Path(args.run_dir or f"runs/{cfg.preset}-{time.strftime('%Y%m%d-%H%M%S')}")
    with training_bar(cfg.learning.episodes, args.json) as on_progress:
        with stop_on_signals() as stopped:
            result = train_serial(cfg, run_dir, resume=args.resume, on_progress=on_progress,
                                  tensorboard=args.tensorboard)
    code = report_training(cfg, result, run_dir, args.json)
    return 128 + stopped["signal"] if result.interrupted and stopped["signal"] else code


def report_training(cfg: Config, result, run_dir: Path, as_json: bool, extra: dict | None = None,
                    footer: str = "") -> int:
    """The end of a training command: a JSON summary, or the final evaluation next to random and
    greedy on the same seeds; exit status 130 after Ctrl-C."""
    summary = {"run_dir": str(run_dir), "counters": vars(result.counters),
               "interrupted": result.interrupted, "final": result.final, **(extra or {})}
    if as_json:
        print(json.dumps(summary))
    elif result.final is not None:
        rows = [("ms-SDRGN" if cfg.model.kind == "ms_sdrgn" else cfg.model.kind, result.final)]
        rows += _reference_rows(cfg, cfg.eval.episodes, cfg.eval.seed)
        c = result.counters
        console().print(metrics_table(
            f"final evaluation, {cfg.eval.episodes} episodes (seed {cfg.eval.seed}); "
            f"{c.episodes} episodes, {c.updates} updates", rows))
        console().print(f"run directory: {run_dir}{footer}")
    else:
        console().print(f"interrupted: final checkpoint written to {run_dir}/checkpoints/latest.pt")
    return 130 if result.interrupted else 0


def _checkpoint_config(args) -> tuple[Config, dict | None]:
    """The config to evaluate with and the checkpoint payload (None for reference policies)."""
    command = args.command
    if args.checkpoint is None:
        if args.policy is None:
            raise UsageError(f"{command}: give --checkpoint PATH or --policy random|greedy")
        if args.shield:
            raise UsageError("--shield: the action shield is a checkpoint's; give --checkpoint")
        return load_config(args.preset or "paper", args.set or []), None
    if args.policy is not None:
        raise UsageError(f"{command}: give --checkpoint or --policy, not both (compare puts "
                         "checkpoints and reference policies side by side)")
    model_sets = [kv for kv in args.set or [] if kv.strip().startswith("model.")]
    if model_sets:
        raise UsageError(f"--set {model_sets[0]}: the model is the checkpoint's; --set changes the "
                         "world (env, reward) it is evaluated in (--shield: its action shield)")
    from sagmcs.deploy.onnx_policy import load_policy   # a .pt or .onnx file (torch)
    stored, _ = load_policy(args.checkpoint)
    cfg = stored if args.preset is None and not args.set else replace(
        load_config(args.preset or stored, args.set or []), model=stored.model)
    if args.shield:
        cfg = replace(cfg, model=replace(cfg.model, action_shield=args.shield == "on"))
    _, payload = load_policy(args.checkpoint, expect=cfg)
    return cfg, payload


def cmd_evaluate(args) -> int:
    dropouts = dropout_list(args.dropout)         # bad input first, before torch
    cfg, payload = _checkpoint_config(args)

    from sagmcs.deploy.onnx_policy import evaluate_loaded
    from sagmcs.env.metrics import summarize
    from sagmcs.policies import make_policy
    from sagmcs.rollout import evaluate_policy
    rows = []
    for p in dropouts:
        if payload is None:
            results = evaluate_policy(cfg, lambda env: make_policy(args.policy, env, seed=args.seed),
                                      args.episodes, seed=args.seed, dropout=p)
        else:
            results = evaluate_loaded(cfg, payload, args.episodes, seed=args.seed, dropout=p)
        rows.append((cfg.env.comm_dropout if p is None else p, summarize(results)))
    from sagmcs.train.checkpoint import checkpoint_file
    label = args.policy if payload is None else str(checkpoint_file(args.checkpoint))  # the file
    if payload is not None and "policy" in payload["learner"]:
        label += " (averaged policy)"                   # learning.policy_average's weights
    if payload is not None and cfg.model.action_shield:
        label += " +shield"
    if args.json:
        print(json.dumps({"policy": label, "preset": cfg.preset, "episodes": args.episodes,
                          "seed": args.seed, "rows": [{"comm_dropout": p, "metrics": m}
                                                      for p, m in rows]}))
        return 0
    console().print(metrics_table(f"{label} on {cfg.preset}, {args.episodes} episodes, seed {args.seed}",
                                  [(f"dropout {p:g}", m) for p, m in rows]))
    return 0


def cmd_render(args) -> int:
    from sagmcs.deploy.onnx_policy import evaluate_loaded
    from sagmcs.env.render import EpisodeRecorder
    from sagmcs.policies import make_policy
    from sagmcs.rollout import evaluate_policy

    cfg, payload = _checkpoint_config(args)
    recorders = []

    def record(env):
        recorders.append(EpisodeRecorder(env))
        return recorders[-1]

    if payload is None:
        evaluate_policy(cfg, lambda env: make_policy(args.policy, env, seed=args.seed), 1,
                        seed=args.seed, recorder_factory=record)
    else:
        evaluate_loaded(cfg, payload, 1, seed=args.seed, recorder_factory=record)
    recorders[0].save(args.out)
    console().print(f"episode rendered to {args.out}")
    return 0


def cmd_plot(args) -> int:
    from sagmcs.train.checkpoint import load_checkpoint
    from sagmcs.train.plots import plot_learning_curves
    references = None
    if args.references:
        cfg, _ = load_checkpoint(args.run_dir[0])
        references = dict(_reference_rows(cfg, cfg.eval.episodes, cfg.eval.seed))
    path = plot_learning_curves(args.run_dir, args.out, references)
    console().print(f"learning curves written to {path}")
    return 0


def add_parsers(sub) -> dict:
    from sagmcs.cli.common import add_config_args, positive_int

    p = sub.add_parser("train", help="train ms-SDRGN or a baseline")
    add_config_args(p)
    p.add_argument("--serial", action="store_true", help="everything in one process, no Ray")
    p.add_argument("--episodes", type=positive_int, help="training episodes in all (learning.episodes; with --resume the run's "
                        "new total, not episodes more)")
    p.add_argument("--threads", type=positive_int,
                   help="torch threads of the learner (default: the cores idle at the start, "
                        "or OMP_NUM_THREADS; sets services.learner_threads for a Ray run)")
    p.add_argument("--run-dir", help="run directory (default runs/<preset>-<time>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir")
    p.add_argument("--tensorboard", action="store_true",
                   help="also write the curves to RUN_DIR/tensorboard (tensorboard --logdir)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_train)
    train = p

    p = sub.add_parser("plot", help="learning curves of a run directory as PNG")
    p.add_argument("--run-dir", required=True, action="append",
                   help="run directory (repeatable: one curve per run)")
    p.add_argument("--out", required=True, type=png_file, help="PNG path")
    p.add_argument("--references", action="store_true",
                   help="draw random and greedy on the run's evaluation seeds")
    p.set_defaults(func=cmd_plot)

    for name, helptext in (("evaluate", "evaluate a checkpoint or a reference policy"),
                           ("render", "render one episode of a checkpoint or reference policy")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--checkpoint", help="checkpoint file, run directory, or exported "
                                            "policy (.pt or .onnx)")
        p.add_argument("--policy", choices=["random", "greedy"])
        p.add_argument("--preset", help=f"{name} on this preset (default: the checkpoint's)")
        p.add_argument("--set", action="append", metavar="KEY=VALUE")
        p.add_argument("--seed", type=int, default=12345)
        p.add_argument("--shield", choices=["on", "off"],
                       help="the checkpoint's action shield on or off (default: as its config "
                            "says; model.action_shield)")
        if name == "evaluate":
            p.add_argument("--episodes", type=positive_int, default=32)
            p.add_argument("--dropout", help="comma-separated dropout values, e.g. 0,0.5,1")
            p.add_argument("--json", action="store_true")
            p.set_defaults(func=cmd_evaluate)
        else:
            p.add_argument("--out", required=True, type=gif_file, help="GIF path")
            p.set_defaults(func=cmd_render)
    return {"train": train}
