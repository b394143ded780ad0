"""``sagmcs bench env|inference|learner|replay|onboard``: the simulator layer's benchmarks (the code in
``sagmcs.bench``), a table or ``--json``; every report names the machine and the commit."""

from __future__ import annotations

import json

from sagmcs.cli.common import (UsageError, add_config_args, config_from_args, console,
                               int_list, positive_float, positive_int, print_rows)


def cmd_bench_env(args) -> int:
    from sagmcs.bench import bench_env, machine_info, pin_to_one_core

    cfg = config_from_args(args)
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
    print_rows(f"env benchmark, preset {cfg.preset}, one core ({report['cpu']}, "
               f"commit {report['commit']})",
               ("num envs", "env steps/s", "agent steps/s", "seconds"),
               ((str(r["num_envs"]), f"{r['env_steps_per_s']:,.0f}",
                 f"{r['agent_steps_per_s']:,.0f}", f"{r['seconds']:.2f}") for r in runs))
    return 0


def _print_report(title: str, report: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(report))
        return
    from rich.table import Table
    table = Table(title=title)
    table.add_column("measure")
    table.add_column("value", justify="right")
    for key, value in report.items():
        table.add_row(key, f"{value:,.2f}" if isinstance(value, float) else str(value))
    console().print(table)


def cmd_bench_inference(args) -> int:
    from sagmcs.bench import bench_inference, machine_info
    cfg = config_from_args(args)
    report = {"preset": cfg.preset, "model": cfg.model.kind, **machine_info(),
              **bench_inference(cfg, args.num_envs)}
    _print_report(f"inference benchmark, preset {cfg.preset}", report, args.json)
    return 0


def cmd_bench_learner(args) -> int:
    from sagmcs.bench import bench_learner, machine_info
    if args.device is not None:
        args.set = (args.set or []) + [f"learning.device={args.device}"]
    cfg = config_from_args(args)
    if args.learners:
        if args.batches_from is not None:
            raise UsageError("--batches-from: times one learner; drop --learners")
        if args.local_cnn != "sparse":
            raise UsageError("--local-cnn: the dense comparison times one learner; drop --learners")
        return _bench_learner_group(cfg, args)
    if args.rounds != 1:
        raise UsageError("--rounds: takes turns between learner group sizes; give --learners too")
    report = {"preset": cfg.preset, "model": cfg.model.kind, **machine_info(),
              **bench_learner(cfg, seconds=args.seconds, local_cnn=args.local_cnn,
                             policy_from=args.batches_from)}
    _print_report(f"learner benchmark, preset {cfg.preset}", report, args.json)
    return 0


def _bench_learner_group(cfg, args) -> int:
    from sagmcs.bench import machine_info
    from sagmcs.bench.group import bench_learner_group
    report = {"preset": cfg.preset, "model": cfg.model.kind, "precision": cfg.learning.precision,
              **machine_info(), **bench_learner_group(cfg, args.learners, seconds=args.seconds,
                                                     rounds=args.rounds)}
    if args.json:
        print(json.dumps(report))
        return 0

    def opt(value, fmt):
        return "–" if value is None else format(value, fmt)

    print_rows(f"learner group benchmark, preset {cfg.preset}, batch {report['batch_size']}, one "
               f"thread per learner, median of {report['rounds']} round(s) ({report['cpu']}, commit "
               f"{report['commit']})",
               ("learners", "updates/s", "speed-up", "ms/update", "all-reduce MB", "all-reduce ms",
                "waiting in it, per rank"),
               ((str(r["learners"]), f"{r['updates_per_s']:.2f}", opt(r["speedup"], ".2f"),
                 f"{r['ms_per_update']:.1f}", f"{r['allreduce_bytes'] / 1e6:.2f}",
                 opt(r.get("allreduce_ms"), ".2f"),
                 " / ".join(f"{w:.0%}" for w in r["rank_wait_share"]) if "rank_wait_share" in r
                 else "–") for r in report["runs"]))
    return 0


def cmd_bench_replay(args) -> int:
    from sagmcs.bench import machine_info
    from sagmcs.models import recurrent_size
    from sagmcs.bench.replay import bench_replay
    cfg = config_from_args(args)
    hidden = recurrent_size(cfg.model)
    report = {"preset": cfg.preset, **machine_info(),
              **bench_replay(cfg, hidden, cfg.learning.batch_size)}
    _print_report(f"replay benchmark, preset {cfg.preset}", report, args.json)
    return 0


def cmd_bench_onboard(args) -> int:
    from sagmcs.bench import machine_info, pin_to_one_core
    from sagmcs.deploy import is_onnx
    from sagmcs.bench.onboard import bench_onboard
    if is_onnx(args.checkpoint):
        raise UsageError("--checkpoint: give the torch checkpoint or policy file (.pt or a run "
                         "directory): the bench times torch against the ONNX file it exports")
    cpu = pin_to_one_core()
    report = {**machine_info(), "pinned_cpu": cpu,
              **bench_onboard(args.checkpoint, repeats=args.repeats, warmup=args.warmup)}
    if args.json:
        print(json.dumps(report))
        return 0
    from rich.table import Table
    table = Table(title=f"one decision of {report['model']} ({report['preset']}), one thread: "
                        f"{report['cpu']} ({report['cpu_flags'] or 'no AVX2'}), commit "
                        f"{report['commit']}")
    for column in ("call", "E × U", "torch p50 ms", "torch p99 ms", "onnx p50 ms",
                   "onnx p99 ms", "p50 speed-up", "max |Δq|"):
        table.add_column(column, justify="left" if column == "call" else "right")
    for row in report["calls"]:
        table.add_row(row["call"], f"{row['num_envs']} × {row['num_uavs']}",
                      *(f"{row[k]:.3f}" for k in ("torch_p50_ms", "torch_p99_ms", "onnx_p50_ms",
                                                   "onnx_p99_ms")),
                      f"{row['speedup_p50']:.2f}×", f"{row['max_abs_diff']:.1e}")
    out = console()
    out.print(table)
    out.print(f"{report['repeats']} timed calls each after {report['warmup']} warm-up calls; "
              f"one forward pass on prepared inputs (no observation building, no action "
              f"choice); ONNX file {report['onnx_mb']:.2f} MB, torch weights "
              f"{report['torch_weights_mb']:.2f} MB; torch {report['torch']} "
              f"({report['cpu_capability']}), onnxruntime {report['onnxruntime']}")
    return 0


def add_parsers(bench) -> None:
    """The simulator layer's benchmarks under ``sagmcs bench`` (the service adds ``system`` and
    ``soak``)."""
    p = bench.add_parser("env", help="env steps/s with all observations, on one core")
    add_config_args(p)
    p.add_argument("--num-envs", type=int_list, default=[64], help="E, or a list like 16,64,256")
    p.add_argument("--episodes", type=positive_int, default=3, help="timed episodes per E")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_env)
    for name, func, helptext in (
            ("inference", cmd_bench_inference, "agent-forwards/s, fp32 and bf16"),
            ("learner", cmd_bench_learner, "updates/s and GFLOP/s against the matmul peak"),
            ("replay", cmd_bench_replay, "bytes per stored step, inserts/s, batch latency")):
        p = bench.add_parser(name, help=helptext)
        add_config_args(p)
        if name == "inference":
            p.add_argument("--num-envs", type=positive_int, default=64)
        if name == "learner":
            p.add_argument("--seconds", type=positive_float, default=3.0,
                           help="timed seconds per precision")
            p.add_argument("--device", choices=["auto", "cpu", "cuda"],
                           help="learning.device (default: the config's, auto)")
            p.add_argument("--local-cnn", choices=["sparse", "dense"], default="sparse",
                           help="the local CNN on its active positions only (the model's own "
                                "path, default) or as dense layers, to compare")
            p.add_argument("--batches-from", metavar="CHECKPOINT",
                           help="time batches of episodes flown by this checkpoint's policy "
                                "(checkpoint, run directory or policy .pt file made for the same "
                                "shapes; default: a random policy's episodes)")
            p.add_argument("--learners", type=int_list, metavar="N,N,…",
                           help="time a learner group of each size instead (one thread each, "
                                "the same global batch split over them), e.g. 1,2")
            p.add_argument("--rounds", type=positive_int, default=1,
                           help="with --learners: the sizes take turns this many times and each "
                                "reports its median round (default 1)")
        p.add_argument("--json", action="store_true")
        p.set_defaults(func=func)
    p = bench.add_parser("onboard", help="one decision's latency: torch eager against "
                                         "onnxruntime, one thread (the deploy extra)")
    p.add_argument("--checkpoint", required=True,
                   help="checkpoint file, run directory or policy .pt file")
    p.add_argument("--repeats", type=positive_int, default=1000, help="timed calls per runtime")
    p.add_argument("--warmup", type=positive_int, default=50, help="untimed calls first")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_onboard)
