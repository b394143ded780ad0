"""``sagmcs experiment run``: a study's grid on Ray, one trial per Ray task with its CPU share
(``--cpus-per-trial``, and a GPU share with ``--gpus-per-trial``), so two cores run two trials at
once and a cluster runs as many as it has room for. Each trial is the serial trainer on an
ordinary run directory (with its curves in ``<trial>/tensorboard``, so that ``tensorboard
--logdir OUT`` shows every trial), which is what makes the experiment resumable: a finished trial is
skipped, an interrupted one resumes from its ``latest.pt``. Ctrl-C (or SIGTERM) cancels the
running trials, which then write their final checkpoint.

Ray Tune was weighed and not used: its trial checkpointing would duplicate the run directories
that already resume, and it would add pandas and pyarrow to the install for a fixed grid.
"""

from __future__ import annotations

import os
import time
from typing import Any, Callable

import ray

from sagmcs.config import ConfigError
from sagmcs.experiment.grid import Grid, Trial, trial_lock

#: Seconds a cancelled trial gets to write its final checkpoint.
CANCEL_GRACE_S = 120.0


@ray.remote(max_retries=0)
def run_trial(cfg, path: str, resume: bool, threads: int) -> dict[str, Any]:
    import signal

    import torch
    # Ray cancels a running task with a SIGINT, which a worker started by a raylet that ignores
    # SIGINT (see start_ray) would ignore too: re-armed, it is the KeyboardInterrupt on which
    # train_serial writes its final checkpoint
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:
        pass                          # not the worker's main thread: cancel cannot reach it
    torch.set_num_threads(max(1, int(threads)))
    from sagmcs.train.rundir import RunDir
    from sagmcs.train.serial import train_serial
    with trial_lock(path):
        if not resume:        # stopped before it wrote anything (a cancel during its set-up):
            RunDir(path).discard()                                   # it starts over
        result = train_serial(cfg, path, resume=resume, tensorboard=True)
    return {"counters": vars(result.counters), "interrupted": result.interrupted,
            "final": result.final, "pid": os.getpid()}


def pending_trials(grid: Grid) -> list[tuple[Trial, bool]]:
    """(trial, resume) for every trial not done; a directory holding another config is refused."""
    out = []
    for trial in grid.trials():
        status = trial.status()
        if status.state == "mismatch":
            raise ConfigError(f"trial {trial.name}: {status.detail}")
        if status.state == "running":
            raise ConfigError(f"trial {trial.name} is {status.detail} (another experiment run?); "
                              f"stop that one first")
        if status.state != "done":
            out.append((trial, status.state == "interrupted"))     # resume from latest.pt
    return out


def run_experiment(grid: Grid, address: str | None = None, cpus_per_trial: float = 1.0,
                   gpus_per_trial: float = 0.0,
                   on_update: Callable[[list[Trial], dict[str, str]], None] | None = None,
                   poll_s: float = 2.0) -> dict[str, str]:
    """Runs every trial that is not done; returns {trial name: done | interrupted | failed: …}.
    ``on_update(trials, states)`` is called every ``poll_s`` while trials run."""
    from services.run.launch import start_ray
    if not cpus_per_trial > 0:
        raise ConfigError(f"--cpus-per-trial: expected > 0, got {cpus_per_trial}")
    if not gpus_per_trial >= 0:
        raise ConfigError(f"--gpus-per-trial: expected >= 0, got {gpus_per_trial}")
    todo = pending_trials(grid)
    states = {t.name: "done" for t in grid.trials()}
    if not todo:
        return states
    started = start_ray(address)
    threads = max(1, int(cpus_per_trial))
    refs = {}
    try:
        for trial, resume in todo:
            ref = run_trial.options(num_cpus=cpus_per_trial, num_gpus=gpus_per_trial).remote(
                trial.config, str(trial.path), resume, threads)
            refs[ref] = trial
            states[trial.name] = "queued"
        try:
            _wait_all(refs, states, grid, on_update, poll_s)
        except KeyboardInterrupt:
            _cancel(refs, states)
    finally:
        if started:
            ray.shutdown()
    return states


def _wait_all(refs: dict, states: dict[str, str], grid: Grid, on_update, poll_s: float) -> None:
    while refs:
        ready, _ = ray.wait(list(refs), num_returns=1, timeout=poll_s)
        for ref in ready:
            trial = refs.pop(ref)
            states[trial.name] = _outcome(ref)
        for trial in refs.values():
            if states[trial.name] == "queued" and trial.status().episodes > 0:
                states[trial.name] = "running"
        if on_update is not None:
            on_update(grid.trials(), states)


def _outcome(ref) -> str:
    try:
        out = ray.get(ref)
    except ray.exceptions.TaskCancelledError:
        return "interrupted"
    except ray.exceptions.RayError as exc:
        cause = getattr(exc, "cause", None) or exc
        return f"failed: {type(cause).__name__}: {str(cause).splitlines()[0] if str(cause) else ''}"
    return "interrupted" if out["interrupted"] else "done"


def _cancel(refs: dict, states: dict[str, str]) -> None:
    """Ctrl-C: a KeyboardInterrupt inside every running trial, which then writes its final
    checkpoint; queued trials are dropped."""
    for ref in refs:
        ray.cancel(ref)
    deadline = time.monotonic() + CANCEL_GRACE_S
    while refs and time.monotonic() < deadline:
        ready, _ = ray.wait(list(refs), num_returns=len(refs), timeout=1.0)
        for ref in ready:
            states[refs.pop(ref).name] = "interrupted"
    for trial in refs.values():
        states[trial.name] = "interrupted"


__all__ = ["run_experiment", "run_trial", "pending_trials"]
