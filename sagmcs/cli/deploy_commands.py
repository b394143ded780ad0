"""``sagmcs bench onboard``: one decision's latency, torch eager against onnxruntime."""

from __future__ import annotations

import json

from sagmcs.cli.common import UsageError, console


def cmd_bench_onboard(args) -> int:
    from sagmcs.bench import machine_info, pin_to_one_core
    from sagmcs.deploy import is_onnx
    from sagmcs.deploy.bench import bench_onboard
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


def add_bench_parsers(bench) -> None:
    from sagmcs.cli.common import positive_int
    p = bench.add_parser("onboard", help="one decision's latency: torch eager against "
                                         "onnxruntime, one thread (the deploy extra)")
    p.add_argument("--checkpoint", required=True,
                   help="checkpoint file, run directory or policy .pt file")
    p.add_argument("--repeats", type=positive_int, default=1000, help="timed calls per runtime")
    p.add_argument("--warmup", type=positive_int, default=50, help="untimed calls first")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_onboard)
