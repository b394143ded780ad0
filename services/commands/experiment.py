"""``sagmcs experiment run`` on the command line: the grid on Ray with a live table of the
trials, the final table, and exit 0 when every trial is done (130/143 after Ctrl-C/SIGTERM,
1 when a trial failed)."""

from __future__ import annotations

import contextlib
import json
import sys


def cmd_experiment_run(args) -> int:
    from rich.live import Live

    from sagmcs.cli.common import console, stop_on_signals
    from sagmcs.cli.experiment_commands import _status_table, status_rows
    from sagmcs.experiment import Grid
    from services.run.experiment import run_experiment

    out = args.out or f"runs/{args.study}-{args.preset}"
    grid = Grid.create(out, args.study, args.preset, args.seeds, tuple(args.set or ()))
    live = (contextlib.nullcontext() if args.json else
            Live(_status_table(grid, status_rows(grid)), console=console(stderr=True),
                 refresh_per_second=1))
    with live:
        def on_update(_trials, states):
            if not args.json:
                live.update(_status_table(grid, status_rows(grid, states)))

        with stop_on_signals() as stopped:
            states = run_experiment(grid, args.address, args.cpus_per_trial, args.gpus_per_trial,
                                    on_update=on_update)
        if not args.json:
            live.update(_status_table(grid, status_rows(grid, states)))
    failed = {n: s for n, s in states.items() if s.startswith("failed")}
    if args.json:
        print(json.dumps({**grid.manifest(), "out": str(grid.path), "trials": states}))
    for name, state in failed.items():
        print(f"sagmcs experiment: trial {name} {state}", file=sys.stderr)
    if stopped["signal"]:
        return 128 + stopped["signal"]
    return 1 if failed else 0


__all__ = ["cmd_experiment_run"]
