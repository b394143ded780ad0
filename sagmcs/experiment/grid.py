"""A study's grid of trials (variant × training seed), each trial an ordinary run directory
``OUT/<variant>/seed<k>``, and ``OUT/experiment.json`` recording what the grid is. Re-running the
same experiment skips finished trials and resumes interrupted ones; a different one in the same
directory is refused."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sagmcs.config import Config, ConfigError, load_config
from sagmcs.experiment.studies import STUDIES, Study, Variant
from sagmcs.files import atomic_write
from sagmcs.train.rundir import RunDir, RunDirError, read_jsonl

MANIFEST = "experiment.json"
#: The file a trial holds while it trains: "host pid".
LOCK = "trial.lock"
#: On another host, a lock whose trial wrote records this recently (seconds) counts as running.
ACTIVE_S = 300.0


@contextlib.contextmanager
def trial_lock(path: str | Path):
    """Marks the trial in ``path`` as being trained by this process while the block runs."""
    lock = Path(path) / LOCK
    lock.parent.mkdir(parents=True, exist_ok=True)
    lock.write_text(f"{socket.gethostname()} {os.getpid()}\n")
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def lock_holder(path: str | Path) -> str | None:
    """"host pid" of a live process training the trial in ``path``, or None. A lock left by a
    dead process on this host is stale; on another host the lock counts while the trial's
    records keep coming."""
    lock, records = Path(path) / LOCK, Path(path) / "training.jsonl"
    try:
        host, pid = lock.read_text().split()
    except (OSError, ValueError):
        return None
    if host == socket.gethostname():
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return None
        except (PermissionError, ValueError):
            pass
        return f"{host} {pid}"
    fresh = records.is_file() and time.time() - records.stat().st_mtime < ACTIVE_S
    return f"{host} {pid}" if fresh else None


@dataclass(frozen=True)
class TrialStatus:
    state: str
    """new (nothing yet), interrupted (a checkpoint to resume from), running (a live process holds
    the trial's lock), done (trained and finally evaluated), mismatch (the directory holds another
    config)."""
    episodes: int = 0
    total: int = 0
    updates: int = 0
    eval_cfe: float | None = None
    best_cfe: float | None = None
    detail: str = ""


@dataclass(frozen=True)
class Trial:
    variant: Variant
    seed: int
    path: Path
    config: Config

    @property
    def name(self) -> str:
        return f"{self.variant.name}/seed{self.seed}"

    def status(self) -> TrialStatus:
        run, total = RunDir(self.path), self.config.learning.episodes
        if not run.config_file.is_file():
            return TrialStatus("new", total=total)
        try:
            run.check_same_run(self.config)
        except RunDirError as exc:
            return TrialStatus("mismatch", total=total, detail=str(exc).replace("--resume: ", ""))
        rows = read_jsonl(run.training_file)
        evals = run.read_evaluations()
        last = rows[-1] if rows else {}
        cfes = [e["cfe"]["mean"] for e in evals]
        common = dict(episodes=int(last.get("episode", 0)), total=total,
                      updates=int(last.get("updates", 0)), eval_cfe=cfes[-1] if cfes else None,
                      best_cfe=max(cfes) if cfes else None)
        if run.latest_checkpoint() is None:
            holder = lock_holder(self.path)
            return TrialStatus("running" if holder else "new", **common,
                               detail=f"trained by {holder}" if holder else "")
        finished = (common["episodes"] >= total and evals
                    and evals[-1]["updates"] == common["updates"])
        if finished:
            return TrialStatus("done", **common)
        holder = lock_holder(self.path)
        if holder is not None:
            return TrialStatus("running", **common, detail=f"trained by {holder}")
        return TrialStatus("interrupted", **common)


class Grid:
    """The trials of ``study`` on ``preset`` with ``seeds`` training seeds (0 … seeds−1) and the
    user's ``sets`` under every trial's own overrides."""

    def __init__(self, path: str | Path, study: Study, preset: str, seeds: int,
                 sets: tuple[str, ...] = ()):
        if seeds < 1:
            raise ConfigError(f"--seeds: expected an integer >= 1, got {seeds}")
        self.path, self.study, self.preset = Path(path), study, preset
        self.seeds, self.sets = int(seeds), tuple(sets)
        # seed-major: a grid stopped half way has its first seeds of every variant
        self._trials = [Trial(v, k, self.path / v.name / f"seed{k}",
                              load_config(preset, [*self.sets, *v.overrides, f"learning.seed={k}"]))
                        for k in range(self.seeds) for v in study.variants]

    def manifest(self) -> dict[str, Any]:
        return {"study": self.study.name, "preset": self.preset, "seeds": self.seeds,
                "sets": list(self.sets)}

    @classmethod
    def create(cls, path: str | Path, study: str, preset: str, seeds: int,
               sets: tuple[str, ...] = ()) -> "Grid":
        """The grid, with its manifest written; the same grid when ``path`` already holds it,
        a one-line ConfigError when it holds another."""
        if study not in STUDIES:
            raise ConfigError(f"study: unknown study {study!r}; choose {', '.join(STUDIES)}")
        grid = cls(path, STUDIES[study], preset, seeds, sets)
        file = grid.path / MANIFEST
        if file.is_file():
            stored = cls.open(path).manifest()
            if stored != grid.manifest():
                diff = ", ".join(f"{k} {stored[k]!r} (asked {grid.manifest()[k]!r})"
                                 for k in stored if stored[k] != grid.manifest()[k])
                raise ConfigError(f"--out: {grid.path} holds another experiment: {diff}")
            return grid
        try:
            grid.path.mkdir(parents=True, exist_ok=True)
            text = json.dumps(grid.manifest(), indent=2) + "\n"
            atomic_write(file, lambda f: f.write(text.encode()))
        except OSError as exc:
            raise ConfigError(f"--out: cannot use {grid.path} ({exc.strerror or exc})") from None
        return grid

    @classmethod
    def open(cls, path: str | Path) -> "Grid":
        file = Path(path) / MANIFEST
        try:
            data = json.loads(file.read_text())
            return cls(path, STUDIES[data["study"]], data["preset"], int(data["seeds"]),
                       tuple(data.get("sets", ())))
        except FileNotFoundError:
            raise ConfigError(f"{path}: not an experiment directory (no {MANIFEST})") from None
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"{file}: unreadable experiment manifest ({exc})") from None

    def trials(self) -> list[Trial]:
        return list(self._trials)


__all__ = ["Grid", "Trial", "TrialStatus", "MANIFEST", "trial_lock", "lock_holder"]
