"""``sagmcs train`` without ``--serial``: the arguments into a config, the progress bar, the
distributed run (:func:`services.run.launch.train_distributed`) and the final table; bad input is
one line and exit status 2."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from services.run.supervision import TrainingFailed


#: At and below this many CPUs the learner cannot have a core of its own (services.pin_cores), and
#: the serial trainer outran the service in every `bench system` run that shared the cores
#: (0.59–0.85× on 2 cores unpinned, docs/benchmarks.md): the learner is the bottleneck.
FEW_CORES = 1


def few_cores_note(address: str | None, cpus: int | None) -> str | None:
    """A one-line hint for a local cluster on a machine where ``--serial`` trains faster."""
    if address is not None or cpus is None or cpus > FEW_CORES:
        return None
    return (f"sagmcs train: note: on {cpus} CPU{'s' if cpus > 1 else ''} the serial trainer "
            "(--serial) runs more env steps/s than the distributed service (docs/benchmarks.md)")


def run_from_args(args) -> int:
    """``sagmcs train`` (without --serial) with parsed arguments: the progress bar, the run and
    the final table; bad input is one line and exit 2, found before torch is imported where it
    can be (two of a bad command's three seconds)."""
    from sagmcs.cli.common import UsageError, config_from_args, stop_on_signals, training_bar
    from sagmcs.cli.train_commands import report_training
    from sagmcs.config import ConfigError, with_episodes
    from services.commands.flags import CONFIG_PORT, security_from_args

    run_dir = None
    try:
        if args.resume and not args.run_dir:
            raise UsageError("--resume: give --run-dir, the run directory to continue")
        for flag in ("envs_per_actor", "num_actors", "num_shards", "num_learners"):
            if getattr(args, flag) is not None:
                args.set = (args.set or []) + [f"services.{flag}={getattr(args, flag)}"]
        if getattr(args, "threads", None):
            args.set = (args.set or []) + [f"services.learner_threads={args.threads}"]
        cfg = with_episodes(config_from_args(args), args.episodes)
        host = args.host or cfg.services.bind_host
        metrics_port = cfg.services.metrics_port if args.metrics_port == CONFIG_PORT else args.metrics_port
        grpc_port = cfg.services.grpc_port if args.grpc_port == CONFIG_PORT else args.grpc_port
        token, tls = security_from_args(args, host if grpc_port is not None
                                        else "127.0.0.1")     # no API served: nothing to guard
        from sagmcs.learning.learner import check_precision
        from services.run.launch import Endpoints, train_distributed
        check_precision(cfg)
        run_dir = Path(args.run_dir or f"runs/{cfg.preset}-{time.strftime('%Y%m%d-%H%M%S')}")
        total = None if args.duration is not None else cfg.learning.episodes
        note = few_cores_note(args.address, os.cpu_count())
        with training_bar(total, args.json, "starting Ray", note) as on_progress:
            with stop_on_signals() as stopped:
                result = train_distributed(
                    cfg, run_dir, resume=args.resume, duration=args.duration,
                    address=args.address, on_progress=on_progress,
                    endpoints=Endpoints(metrics_port, grpc_port, host, token, tls),
                    tensorboard=args.tensorboard)
    except (UsageError, ConfigError, ValueError, OSError) as exc:
        print(f"sagmcs train: error: {exc}", file=sys.stderr)
        return 2
    except TrainingFailed as exc:
        kept = run_dir is not None and (run_dir / "config.json").exists()
        where = f"; run directory {run_dir}" if kept else ""
        print(f"sagmcs train: error: {exc}{where}", file=sys.stderr)
        return 1
    code = report_training(cfg, result, run_dir, args.json,
                           extra={"restarts": result.restarts, "components": result.components},
                           footer=f"  (restarts: {result.restarts['total']})")
    return 128 + stopped["signal"] if result.interrupted and stopped["signal"] else code


__all__ = ["run_from_args", "few_cores_note"]
