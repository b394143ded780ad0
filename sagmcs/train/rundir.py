"""A run directory: ``config.json`` (resolved config and its hash), ``checkpoints/``,
``evaluations.jsonl`` (one line per evaluation) and ``training.jsonl`` (one line per episode
batch). Every file is written whole or appended line by line, so a crash leaves it readable."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from sagmcs.config import Config, ConfigError, config_from_dict, config_hash
from sagmcs.files import atomic_write

#: Fields a resumed run may change: how long to train.
RESUMABLE_CHANGES = ("learning.episodes",)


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

    def prepare(self, cfg: Config, resume: bool) -> None:
        if self.path.exists() and not self.path.is_dir():
            raise RunDirError(f"--run-dir: {self.path} exists and is not a directory")
        if resume:
            if not self.config_file.is_file():
                raise RunDirError(f"--resume: {self.path} holds no run (no config.json)")
            self._check_same_run(cfg)
        elif self.config_file.exists():
            raise RunDirError(f"--run-dir: {self.path} already holds a run; pass --resume to "
                              "continue it or choose another directory")
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        text = json.dumps({"config_hash": config_hash(cfg), **cfg.to_dict()}, indent=2) + "\n"
        atomic_write(self.config_file, lambda f: f.write(text.encode()))

    def _check_same_run(self, cfg: Config) -> None:
        try:
            stored = config_from_dict(json.loads(self.config_file.read_text()))
        except (ValueError, TypeError) as exc:
            raise RunDirError(f"--resume: {self.config_file} is unreadable ({exc})") from None
        old, new = _flatten(stored.to_dict()), _flatten(cfg.to_dict())
        for key in old:
            if key not in RESUMABLE_CHANGES and old[key] != new.get(key):
                raise RunDirError(f"--resume: {key} is {new.get(key)!r} but the run in "
                                  f"{self.path} used {old[key]!r}")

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
        with open(path, "a") as f:
            f.write(json.dumps(record) + "\n")
            f.flush()


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The complete lines of a JSON-lines file (a torn last line from a crash is skipped)."""
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows
