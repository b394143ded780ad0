"""``sagmcs experiment run|status|report``: the paper's studies as grids of training runs.
``run`` needs Ray and lives in the service layer (``services.commands.experiment``)."""

from __future__ import annotations

import json
from pathlib import Path

from sagmcs.cli.common import UsageError, console, nonnegative_float, output_file, positive_int


def _status_table(grid, rows):
    from rich.table import Table
    table = Table(title=f"{grid.study.title} — {grid.path} (preset {grid.preset}, "
                        f"{grid.seeds} seed(s))")
    for col in ("trial", "state", "episodes", "updates", "last eval CFE", "best eval CFE"):
        table.add_column(col, justify="left" if col in ("trial", "state") else "right")
    for name, s, state in rows:
        fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
        table.add_row(name, state, f"{s.episodes}/{s.total}", str(s.updates), fmt(s.eval_cfe),
                      fmt(s.best_cfe))
    return table


def status_rows(grid, states: dict[str, str] | None = None):
    """(trial name, TrialStatus, state shown) for every trial; ``states`` (a runner's) wins."""
    rows = []
    for t in grid.trials():
        s = t.status()
        shown = s.state if s.state == "done" or not states else states.get(t.name, s.state)
        rows.append((t.name, s, shown))
    return rows


def cmd_experiment_status(args) -> int:
    from sagmcs.experiment import Grid
    grid = Grid.open(args.dir)
    rows = status_rows(grid)
    if args.json:
        print(json.dumps({**grid.manifest(), "trials": {n: vars(s) for n, s, _ in rows}}))
    else:
        console().print(_status_table(grid, rows))
        if any(state == "interrupted" for *_, state in rows):
            console().print("interrupted: re-run `sagmcs experiment run` with the same "
                            "arguments to resume")
    return 0


def cmd_experiment_report(args) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from sagmcs.experiment import Grid
    from sagmcs.experiment.report import build_report, write_report
    from sagmcs.seeds import check_eval_seed, eval_batches
    grid = Grid.open(args.dir)
    check_eval_seed(args.seed, eval_batches(args.episodes))
    if not any(t.status().state == "done" for t in grid.trials()):
        raise UsageError(f"report: no finished trial in {grid.path} yet "
                         f"(sagmcs experiment status {grid.path})")
    columns = (TextColumn("[bold]report[/] {task.fields[label]}"), BarColumn(),
               TextColumn("{task.completed:,.0f} env steps"), TimeElapsedColumn())
    with Progress(*columns, console=console(stderr=True), disable=args.json) as progress:
        task = progress.add_task("report", total=None, label="")
        report = build_report(grid, args.episodes, args.seed, args.checkpoint,
                              on_step=lambda n: progress.advance(task, n),
                              on_label=lambda label: progress.update(task, label=label))
    paths = write_report(grid, report)
    if args.marl_eval:
        from sagmcs.experiment.report import marl_eval_export
        from sagmcs.files import atomic_write
        layout = marl_eval_export(grid, args.episodes, args.seed, args.checkpoint)
        atomic_write(args.marl_eval, lambda f: f.write(json.dumps(layout).encode()))
        paths.append(Path(args.marl_eval))
    if args.json:
        print(json.dumps({"files": [str(p) for p in paths], **report}))
        return 0
    console().print(paths[1].read_text())
    console().print("written: " + ", ".join(str(p) for p in paths))
    return 0


def add_parsers(sub) -> dict:
    from sagmcs.experiment.studies import STUDIES
    exp = sub.add_parser("experiment", help="the paper's studies as grids of training runs")
    cmds = exp.add_subparsers(dest="experiment_command", required=True)

    p = cmds.add_parser("run", help="train a study's grid on Ray (resumable: re-run to continue)")
    p.add_argument("study", choices=sorted(STUDIES))
    p.add_argument("--preset", default="small", help="preset (or YAML/JSON config file) every "
                   "trial starts from (default small)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config field of every trial (repeatable)")
    p.add_argument("--seeds", type=positive_int, default=2, help="training seeds per variant")
    p.add_argument("--out", help="experiment directory (default runs/<study>-<preset>)")
    p.add_argument("--address", help="join a Ray cluster (auto or HOST:PORT) instead of "
                   "starting one")
    p.add_argument("--cpus-per-trial", type=positive_int, default=1,
                   help="CPU cores (and torch threads) per trial")
    p.add_argument("--gpus-per-trial", type=nonnegative_float, default=0.0, help="GPU share per trial")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_needs_services)
    run = p

    p = cmds.add_parser("status", help="each trial's state and progress")
    p.add_argument("dir", help="experiment directory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_experiment_status)

    p = cmds.add_parser("report", help="evaluate the finished trials on held-out worlds; "
                        "report.md, report.json and report.png")
    p.add_argument("dir", help="experiment directory")
    p.add_argument("--episodes", type=positive_int, default=128, help="held-out episodes per trial")
    p.add_argument("--seed", type=int, default=2026, help="held-out seed (not the eval seed)")
    p.add_argument("--checkpoint", choices=["best", "latest"], default="best",
                   help="best.pt (picked by validation CFE) or latest.pt of each trial")
    p.add_argument("--marl-eval", metavar="FILE", type=output_file,
                   help="also write the per-episode results in marl-eval's JSON layout")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_experiment_report)
    return {"experiment run": run}


def _needs_services(args) -> int:
    raise UsageError("experiment run: runs its grid on Ray, in the service layer; use the "
                     "installed `sagmcs` console script (or `python -m sagmcs`)")
