"""A run directory: ``config.json`` (resolved config and its hash), ``checkpoints/``,
``evaluations.jsonl`` (one line per evaluation) and ``training.jsonl`` (one line per episode
batch). Every file is written whole or appended line by line, so a crash leaves it readable:
a last line torn by a crash is set aside in ``<name>.torn`` before the next record is appended."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

from sagmcs.config import Config, ConfigError, config_from_dict, config_hash
from sagmcs.files import atomic_write

#: Fields a resumed run may change: how long to train, on which device, how often to
#: checkpoint and whether to keep every evaluated policy (none of them changes what is learned).
RESUMABLE_CHANGES = ("learning.episodes", "learning.device", "learning.checkpoint_interval_s",
                     "eval.keep_policies")
#: Suffix of the file that keeps the torn last lines of a JSON-lines file.
TORN_SUFFIX = ".torn"

log = logging.getLogger(__name__)


class RunDirError(ConfigError):
    """The run directory cannot be used as asked."""


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = list(v) if isinstance(v, tuple) else v
    return out


class RunDir:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"
        self.config_file = self.path / "config.json"
        self.evaluations_file = self.path / "evaluations.jsonl"
        self.training_file = self.path / "training.jsonl"
        self._created: list[Path] = []      # directories the last prepare() made, deepest first

    def prepare(self, cfg: Config, resume: bool, by_episodes: bool = True) -> None:
        """Check that the directory can hold (or continue) this run and write ``config.json``.
        Refusals and OS errors are one RunDirError line; nothing is left half-made.
        ``by_episodes``: the run ends at ``learning.episodes`` (a total), so a resume must not
        ask for fewer than the checkpoint has played (False: it ends at a duration)."""
        created = []                # directories this call makes, removed again if it fails
        try:
            if self.path.exists() and not self.path.is_dir():
                raise RunDirError(f"--run-dir: {self.path} exists and is not a directory")
            if resume:
                if not self.config_file.is_file():
                    raise RunDirError(f"--resume: {self.path} holds no run (no config.json)")
                self.check_same_run(cfg)
                if self.latest_checkpoint() is None:
                    raise RunDirError(self._no_checkpoint())
                if by_episodes:
                    self._check_episodes_ahead(cfg.learning.episodes)
            elif self.config_file.exists():
                raise RunDirError(f"--run-dir: {self.path} already holds a run; pass --resume to "
                                  "continue it or choose another directory")
            missing = self.checkpoints
            while not missing.exists() and missing != missing.parent:
                created.append(missing)
                missing = missing.parent
            self.checkpoints.mkdir(parents=True, exist_ok=True)
            text = json.dumps({"config_hash": config_hash(cfg), **cfg.to_dict()}, indent=2) + "\n"
            atomic_write(self.config_file, lambda f: f.write(text.encode()))
            self._created = created
        except OSError as exc:
            for directory in created:           # deepest first; only if still empty
                try:
                    directory.rmdir()
                except OSError:
                    pass
            where = f": {exc.filename}" if exc.filename else ""
            raise RunDirError(f"--run-dir: cannot use {self.path} "
                              f"({exc.strerror or exc}{where})") from None

    def discard(self) -> None:
        """Undo ``prepare`` of a new run that failed to start (no checkpoint, no records yet):
        remove ``config.json``, ``checkpoints/`` and the directories ``prepare`` made, each only
        if empty, so that the same command can run again and leaves no trace. A run that wrote
        anything is left as it is."""
        if self.latest_checkpoint() is not None or self.evaluations_file.exists() \
                or self.training_file.exists():
            return
        made = [(d, Path.rmdir) for d in self._created if d != self.checkpoints]
        for path, remove in ((self.config_file, Path.unlink), (self.checkpoints, Path.rmdir), *made):
            try:
                remove(path)
            except OSError:
                pass

    def _no_checkpoint(self) -> str:
        records = [f.name for f in (self.evaluations_file, self.training_file)
                   if f.is_file() and f.stat().st_size > 0]
        if records:
            return (f"--resume: {self.path} has records ({', '.join(records)}) but no checkpoint "
                    f"(checkpoints/latest.pt) to resume from; start a new run in another "
                    f"--run-dir, or remove {self.path} to start over there")
        return (f"--resume: {self.path} has no checkpoint (checkpoints/latest.pt) to resume from; "
                f"remove it to start over there, or choose another --run-dir")

    def check_same_run(self, cfg: Config) -> None:
        """RunDirError (one line) when ``cfg`` differs from the stored run in a field that a
        resume cannot change. The stored file is read as written by its version: a field added
        since takes the value that version ran with (the schema default), not the preset's."""
        try:
            stored = config_from_dict(json.loads(self.config_file.read_text()), stored=True)
        except (ValueError, TypeError) as exc:
            raise RunDirError(f"--resume: {self.config_file} is unreadable ({exc})") from None
        old, new = _flatten(stored.to_dict()), _flatten(cfg.to_dict())
        for key in old:
            if key not in RESUMABLE_CHANGES and old[key] != new.get(key):
                raise RunDirError(f"--resume: {key} is {new.get(key)!r} but the run in "
                                  f"{self.path} used {old[key]!r}")

    def _check_episodes_ahead(self, episodes: int) -> None:
        from sagmcs.train.checkpoint import checkpoint_episodes
        done = checkpoint_episodes(self.latest_checkpoint())
        if done is not None and episodes < done:
            raise RunDirError(f"--episodes: learning.episodes {episodes} is fewer than the "
                              f"{done} the run in {self.path} has played; it is the run's "
                              f"total, so pass more than {done} to train on")

    def latest_checkpoint(self) -> Path | None:
        path = self.checkpoints / "latest.pt"
        return path if path.is_file() else None

    def append_evaluation(self, record: dict[str, Any]) -> None:
        self._append(self.evaluations_file, record)

    def append_training(self, record: dict[str, Any]) -> None:
        self._append(self.training_file, record)

    def read_evaluations(self) -> list[dict[str, Any]]:
        return read_jsonl(self.evaluations_file)

    @staticmethod
    def _append(path: Path, record: dict[str, Any]) -> None:
        with open(path, "a+b") as f:
            _set_aside_torn_tail(path, f)
            f.write((json.dumps(record) + "\n").encode())
            f.flush()


def _set_aside_torn_tail(path: Path, f) -> None:
    """If the last line of ``f`` (open "a+b") lacks its newline (a write cut short by a kill or a
    full disk), move it to ``<name>.torn`` and cut it off, so that the next record is never glued
    to it; a whole record that only lacks the newline gets one."""
    end = f.seek(0, os.SEEK_END)
    if end == 0:
        return
    f.seek(end - 1)
    if f.read(1) == b"\n":
        return
    start = end                     # back to the byte after the last newline
    while start > 0:
        f.seek(max(0, start - (1 << 16)))
        chunk = f.read(start - f.tell())
        newline = chunk.rfind(b"\n")
        start -= len(chunk)
        if newline >= 0:
            start += newline + 1
            break
    f.seek(start)
    tail = f.read()
    try:
        whole = isinstance(json.loads(tail), dict)
    except ValueError:              # JSONDecodeError, UnicodeDecodeError
        whole = False
    if whole:
        f.write(b"\n")
        return
    torn = path.with_name(path.name + TORN_SUFFIX)
    with open(torn, "ab") as side:
        side.write(tail + b"\n")
        side.flush()
        os.fsync(side.fileno())
    f.truncate(start)
    log.warning("%s: its last line was torn (%d bytes, no newline); moved to %s", path,
                len(tail), torn)


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The complete lines of a JSON-lines file. A torn last line (a crash mid-write, or a record
    being written now) is skipped; an unreadable line elsewhere is skipped with a warning."""
    if not path.is_file():
        return []
    lines = path.read_bytes().splitlines()
    rows = []
    for i, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except ValueError:          # JSONDecodeError, UnicodeDecodeError
            if i < len(lines) - 1 and line.strip():
                log.warning("%s: line %d is not a JSON record; skipped", path, i + 1)
    return rows
