"""Where the query API gets its answers: the :class:`EvaluationSource` protocol and
:class:`RunDirSource`, which reads a run directory (the serial trainer's, or the distributed one's).
The Ray evaluator actor implements the same protocol."""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, Protocol, runtime_checkable

from services.api.convert import COUNTER_NAMES

log = logging.getLogger(__name__)



#: The component name of the process serving the gRPC API (``query status``'s first row).
API_COMPONENT = "api"


class NotReady(Exception):
    """The source has nothing to answer yet (no checkpoint, no weights); FAILED_PRECONDITION."""


@runtime_checkable
class EvaluationSource(Protocol):
    """What the servicer reads. Each method may be called from several threads at once.

    ``status()`` → ``{"counters": {env_steps, episodes, updates, weights_version, evaluations},
    "components": [{"name", "state", "pid", "restarts"}, …], "run_dir": str, "config_hash": str}``
    (only "counters" is required).

    ``history()`` → the evaluation records, oldest first, as in ``evaluations.jsonl``: step,
    episode, updates, weights_version, time and ``{"mean", "std"}`` for each metric.

    ``evaluate(episodes, seed, dropout)`` → one record of the current policy: ``{"mean", "std"}``
    per metric plus weights_version, updates, seed and comm_dropout as used. ``seed`` or
    ``dropout`` None means the run's own (``eval.seed``, ``env.comm_dropout``). Raises
    :class:`NotReady` when there is nothing to evaluate yet.
    """

    def status(self) -> dict[str, Any]: ...

    def history(self) -> list[dict[str, Any]]: ...

    def evaluate(self, episodes: int, seed: int | None, dropout: float | None) -> dict[str, Any]: ...


# ------------------------------------------------------------------------------ run directory

def _stat_key(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


def _last_jsonl_row(path: Path, tail_bytes: int = 1 << 16) -> dict[str, Any] | None:
    """The last complete JSON line of a file, reading only its tail."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - tail_bytes))
            lines = f.read().splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(row, dict):
            return row
    return None


class RunDirSource:
    """An :class:`EvaluationSource` backed by a run directory (``sagmcs.train.rundir.RunDir``).

    The counters are the latest checkpoint's, moved forward by the newest ``training.jsonl`` row and
    evaluation (checkpoints are written every few minutes, those files every episode batch).
    ``evaluate()`` loads the latest checkpoint (cached until it changes) and runs
    ``sagmcs.train.serial.evaluate_network`` in this process. ``components`` (optional) returns
    extra component rows for the status; ``weights`` (optional, a live run's) returns the latest
    published (version, α, weights) or None, and ``evaluate()`` then uses those, so that a run
    answers before its first checkpoint.
    """

    def __init__(self, run_dir: str | Path,
                 components: Callable[[], list[dict[str, Any]]] | None = None,
                 weights: Callable[[], tuple[int, float, dict] | None] | None = None):
        from sagmcs.train.rundir import RunDir

        self.run = RunDir(run_dir)
        self._components = components
        self._weights = weights
        self._lock = threading.Lock()
        self._history: tuple[Any, list[dict[str, Any]]] = (None, [])
        self._checkpoint: tuple[Any, Any, dict[str, Any] | None] = (None, None, None)
        self._started = time.time()

    # -- cached reads
    def history(self) -> list[dict[str, Any]]:
        from sagmcs.train.rundir import read_jsonl

        key = _stat_key(self.run.evaluations_file)
        with self._lock:
            if key is None:
                self._history = (None, [])
            elif key != self._history[0]:
                rows = [r for r in read_jsonl(self.run.evaluations_file) if isinstance(r, dict)]
                self._history = (key, rows)
            return list(self._history[1])

    def _load_checkpoint(self):
        """(config, payload) of the latest checkpoint, or (None, None) when there is none."""
        from sagmcs.train.checkpoint import load_checkpoint

        path = self.run.latest_checkpoint()
        key = None if path is None else _stat_key(path)
        with self._lock:
            if key is not None and key == self._checkpoint[0]:
                return self._checkpoint[1], self._checkpoint[2]
        if key is None:
            return None, None
        cfg, payload = load_checkpoint(path)
        with self._lock:
            self._checkpoint = (key, cfg, payload)
        return cfg, payload

    def _config_hash(self) -> str:
        try:
            return str(json.loads(self.run.config_file.read_text()).get("config_hash", ""))
        except (OSError, ValueError, AttributeError):
            return ""

    # -- EvaluationSource
    def status(self) -> dict[str, Any]:
        seen: dict[str, list[int]] = {k: [0] for k in COUNTER_NAMES}

        def note(key: str, value: Any) -> None:
            if isinstance(value, (int, float)) and not isinstance(value, bool) \
                    and math.isfinite(value):
                seen[key].append(int(value))

        try:
            _, payload = self._load_checkpoint()
        except Exception as exc:   # a torn or foreign checkpoint must not break the status
            log.warning("status: %s", exc)
            payload = None
        for k, v in ((payload or {}).get("counters") or {}).items():
            if k in seen:
                note(k, v)
        row = _last_jsonl_row(self.run.training_file) or {}
        note("env_steps", row.get("env_steps"))
        note("episodes", row.get("episode"))
        note("updates", row.get("updates"))
        history = self.history()
        if history:
            last = history[-1]
            note("env_steps", last.get("step"))
            note("episodes", last.get("episode"))
            note("updates", last.get("updates"))
            note("weights_version", last.get("weights_version"))
        note("evaluations", len(history))
        counters = {k: max(v) for k, v in seen.items()}
        # this process, which answers the queries (its Evaluate runs here); a training run's
        # evaluator actor, which scores the learner on schedule, follows as "evaluator"
        components = [{"name": API_COMPONENT, "state": "running", "pid": os.getpid(), "restarts": 0}]
        if self._components is not None:
            components += list(self._components())
        return {"counters": counters, "components": components, "run_dir": str(self.run.path),
                "config_hash": self._config_hash()}

    def evaluate(self, episodes: int, seed: int | None, dropout: float | None) -> dict[str, Any]:
        from sagmcs.env.metrics import summarize
        from sagmcs.train.builder import evaluate_network
        from sagmcs.train.checkpoint import policy_state

        cfg, payload = self._load_checkpoint()
        live = self._weights() if self._weights is not None else None
        if live is not None:
            version, alpha, model = live
            counters = {"weights_version": version, "updates": version}
            if cfg is None:
                from sagmcs.config import config_from_dict
                cfg = config_from_dict(json.loads(self.run.config_file.read_text()), stored=True)
        elif payload is None:
            raise NotReady(f"no checkpoint yet in {self.run.path}")
        else:
            learner = payload["learner"]
            alpha, model = learner.get("alpha", cfg.learning.alpha_init), policy_state(payload)
            counters = payload.get("counters", {})
        alpha = float(alpha.item() if hasattr(alpha, "item") else alpha)
        seed = cfg.eval.seed if seed is None else int(seed)
        dropout = cfg.env.comm_dropout if dropout is None else float(dropout)
        results = evaluate_network(cfg, model, alpha, episodes, seed, dropout)
        return {**summarize(results), "weights_version": int(counters.get("weights_version", 0)),
                "updates": int(counters.get("updates", 0)), "episodes": episodes, "seed": seed,
                "comm_dropout": dropout}


