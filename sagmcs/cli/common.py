"""Helpers shared by the CLI commands: config arguments, argument types, consoles, tables."""

from __future__ import annotations

import argparse
import math
import contextlib
import signal
import sys
from contextlib import contextmanager

from sagmcs.config import PRESETS, Config, load_config
from sagmcs.train.loop import STOP_SIGNALS


class UsageError(Exception):
    """Bad user input found after argument parsing; reported as one line, exit status 2."""


# ------------------------------------------------------------------------------------ helpers

class OneLineParser(argparse.ArgumentParser):
    """Bad arguments: one line naming the problem and exit status 2, without the usage block
    argparse prints before it (``--help`` still shows the usage). Its subparsers are of this
    class too."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def config_from_args(args) -> Config:
    return load_config(args.config or args.preset, args.set or [])


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="paper", help=f"one of {', '.join(PRESETS)} (default paper)")
    p.add_argument("--config", help="YAML or JSON config file (overrides --preset)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config field, e.g. --set env.num_uavs=10 (repeatable)")


def _integer(text: str, noun: str, ok, expected: str) -> int:
    """``text`` as an int; ArgumentTypeError "expected {noun}" / "expected {expected}, got …"."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {noun}, got {text!r}") from None
    if not ok(value):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {value}")
    return value


def positive_int(text: str) -> int:
    return _integer(text, "an integer", lambda v: v >= 1, "an integer >= 1")


def _finite(text: str, ok, expected: str) -> float:
    """``text`` as a finite float with ``ok(value)``; ArgumentTypeError "expected {expected}"."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (seconds, intervals): ``nan``, ``inf``, 0 and below are refused."""
    return _finite(text, lambda v: v > 0, "a finite number > 0")


def nonnegative_float(text: str) -> float:
    """A finite number >= 0 (a GPU share)."""
    return _finite(text, lambda v: v >= 0, "a finite number >= 0")


def port(text: str) -> int:
    """A TCP port in [0, 65535] (0: a free one)."""
    return _integer(text, "a port number", lambda v: 0 <= v <= 65535, "a port in [0, 65535]")


def output_file(text: str) -> str:
    """A path to write a file to: refused at once when it names a directory, so that a long
    command does not fail after its work (missing parent directories are created on write)."""
    import os
    if os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} is a directory; expected a file path")
    return text


def _output_of(suffix: str):
    """:func:`output_file` that must end in ``suffix`` (the format written: a GIF, a PNG)."""
    def check(text: str) -> str:
        if not text.lower().endswith(suffix):
            raise argparse.ArgumentTypeError(f"expected a {suffix} path (the file is written "
                                             f"as {suffix[1:].upper()}), got {text}")
        return output_file(text)
    return check


gif_file = _output_of(".gif")
png_file = _output_of(".png")


def dropout_list(text: str | None) -> list[float | None]:
    """``--dropout``'s comma-separated probabilities; [None] (the config's) when not given."""
    if text is None:
        return [None]
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--dropout: expected comma-separated numbers, got {text!r}") from None
    bad = [v for v in values if not 0.0 <= v <= 1.0]
    if bad or not values:
        raise UsageError(f"--dropout: every value must be a probability in [0, 1], got {text!r}")
    return values


def int_list(text: str) -> list[int]:
    """Comma-separated integers >= 1 ("1,2,4"); an empty item ("4,,8") is refused."""
    return [positive_int(part) for part in text.split(",")]


@contextmanager
def stop_on_signals():
    """SIGTERM and SIGHUP (Kubernetes, ``ray job stop``, systemd, a closed terminal) stop a command
    the way Ctrl-C does: as a KeyboardInterrupt, so training writes its final checkpoint. SIGINT is
    re-armed too (a shell starts background jobs with it ignored). Yields a dict whose ``signal``
    is the number of the signal received (None until then); the exit status is 128 + it."""
    got = {"signal": None}

    def handler(signum, frame):
        got["signal"] = signum
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield got
    finally:
        for s, old in previous.items():
            signal.signal(s, old)


def console(stderr: bool = False):
    from rich.console import Console
    stream = sys.stderr if stderr else sys.stdout
    return Console(stderr=stderr, width=None if stream.isatty() else 120)


class TrainingStatus:
    """The training bar's status line from progress rows: rates, α (and restarts) from the last
    training record, CFE from the last evaluation, which for the final one comes after every
    record."""

    def __init__(self):
        self.rates, self.cfe, self.alpha, self.restarts = "", None, float("nan"), ""

    def __call__(self, row: dict) -> str:
        if row.get("evaluation") is not None:
            self.cfe = row["evaluation"]["cfe"]["mean"]
        else:
            self.cfe, self.alpha = row.get("eval_cfe"), row.get("alpha", float("nan"))
            self.rates = (f"{row['env_steps_per_s']:,.0f} env steps/s  "
                          f"{row['updates_per_s']:.1f} upd/s  ")
            if "restarts" in row:
                self.restarts = f"  restarts {row['restarts']['total']}"
        cfe = "–" if self.cfe is None else f"{self.cfe:.3f}"
        return f"{self.rates}eval CFE {cfe}  α {self.alpha:.4f}{self.restarts}"


@contextlib.contextmanager
def training_bar(total: int | None, disabled: bool, first_status: str = "starting",
                 note: str | None = None):
    """The training bar on stderr, for the serial and the distributed ``sagmcs train``: yields
    ``on_progress(row)`` for the trainer's progress rows; ``note`` is printed above it once
    training has started. A failure before the first episode leaves the error line, no bar.
    When stderr is not a terminal (a log file, CI) the bar starts with the first row: rich
    prints a blank line for a bar that never showed anything there, which would come before a
    bad command's one-line error."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    status = TrainingStatus()
    columns = (TextColumn("[bold]train[/]"), BarColumn(),
               TextColumn("{task.completed}/{task.total} ep" if total else "{task.completed} ep"),
               TextColumn("{task.fields[status]}"), TimeElapsedColumn())
    progress = Progress(*columns, console=console(stderr=True), disable=disabled)
    task = progress.add_task("train", total=total, status=first_status)
    with contextlib.ExitStack() as stack:
        if progress.console.is_terminal:
            stack.enter_context(progress)

        def on_progress(row):
            nonlocal note
            if not progress.live.is_started:
                stack.enter_context(progress)
            if note is not None:
                progress.console.print(note, markup=False, highlight=False, soft_wrap=True)
                note = None
            episode = row["episode"] if total is None else min(row["episode"], total)
            progress.update(task, completed=episode, status=status(row))

        try:
            yield on_progress
        except BaseException:
            if not progress.tasks[0].completed:
                progress.live.transient = True
            raise


def print_rows(title: str, columns: tuple[str, ...], rows) -> None:
    """A titled table of already formatted rows (every column right-aligned) on stdout."""
    from rich.table import Table
    table = Table(title=title)
    for col in columns:
        table.add_column(col, justify="right")
    for row in rows:
        table.add_row(*row)
    console().print(table)


#: Diagnostics shown next to the metrics when every row has them: (key, column title).
TABLE_DIAGNOSTICS = (("drained_share", "drained"), ("station_visits", "visits/UAV"))


def metrics_table(title: str, rows: list[tuple[str, dict]]):
    from rich.table import Table
    from sagmcs.env.metrics import METRIC_NAMES
    table = Table(title=title)
    table.add_column("", no_wrap=True)
    extra = [(k, t) for k, t in TABLE_DIAGNOSTICS if all(k in summary for _, summary in rows)]
    for name in METRIC_NAMES:
        table.add_column(name, justify="right")
    for _, column in extra:
        table.add_column(column, justify="right")
    for label, summary in rows:
        table.add_row(label, *(_mean_std(k, summary[k])
                               for k in METRIC_NAMES + tuple(k for k, _ in extra)))
    return table


def _mean_std(key: str, stat: dict) -> str:
    """"mean±std", short enough for 8 columns in 120 characters (rewards run to thousands)."""
    digits = 1 if key == "reward" else 3
    return f"{stat['mean']:.{digits}f}±{stat['std']:.{digits}f}"


