"""The phases every training run shares, serial or distributed (DESIGN §4.1): counting what was
acted and learned, evaluating on schedule, keeping ``best.pt``, checkpointing (the first right
after the first updates, then every ``learning.checkpoint_interval_s``), the training and
evaluation records, the final evaluation and the final table. The serial trainer drives it in one process; the Ray
driver drives the same object from the results its actors send back. The canonical loop:

    loop = TrainingLoop(cfg, run, counters)
    while not loop.acting_done():
        episodes, final_metrics = play_episodes(env, actor, seed)     # 1. acting
        replay.add(...)                                               # 2. storing
        loop.acted(len(episodes), steps, final_metrics, actor.epsilon)
        ...updates at the replay ratio...                             # 3. learning
        loop.learned(updates, weights_version, stats, alpha)
        if loop.take_evaluation():                                    # 4. evaluation
            loop.record_evaluation(summary, weights_version, save_policy)
        if loop.checkpoint_due():                                     # 5. checkpoint
            save(); loop.checkpointed()
        loop.record_training()                                        # 6. records
    result = loop.finish(evaluate_final, save, interrupted)           # 7. final table
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from sagmcs.config import Config
from sagmcs.env.metrics import DIAGNOSTIC_NAMES, METRIC_NAMES
from sagmcs.train.rundir import RunDir


#: The signals a training command stops on (Ctrl-C, Kubernetes, systemd, a closed terminal).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def evaluated_policy_name(updates: int) -> str:
    """Where ``eval.keep_policies`` keeps the policy evaluated at ``updates``, under checkpoints/."""
    return f"evaluated/u{int(updates):07d}.pt"


@contextlib.contextmanager
def stop_deferred():
    """Holds back a stop signal until the block is done, then hands it to the handler
    installed before (``sagmcs.cli.common.stop_on_signals``: a KeyboardInterrupt), so that the
    phases inside (storing, learning, evaluation, checkpoint) end at a clean boundary. Off the
    main thread, where no handler runs, it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = {}
    try:             # a signal while the handlers are swapped: those swapped are put back
        for s in STOP_SIGNALS:
            previous[s] = signal.signal(s, lambda signum, frame: held.append(signum))
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
        if held:
            _deliver(held[0], previous[held[0]])


def _deliver(signum: int, handler) -> None:
    """The held signal to the handler it was held from: called here when it is Python's (not sent
    again: a Ray worker's main thread blocks SIGINT, so a re-sent one would stay pending), sent again
    for the default action, dropped where it was ignored."""
    if callable(handler):
        handler(signum, None)
    elif handler == signal.SIG_DFL:
        signal.raise_signal(signum)


@dataclass
class Counters:
    """What --resume continues."""

    episodes: int = 0
    env_steps: int = 0
    updates: int = 0
    weights_version: int = 0
    evaluations: int = 0


@dataclass
class TrainResult:
    counters: Counters
    final: dict[str, dict[str, float]] | None
    history: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False


class TrainingLoop:
    """The bookkeeping of one training run over its run directory."""

    def __init__(self, cfg: Config, run: RunDir, counters: Counters | None = None,
                 on_progress: Callable[[dict[str, Any]], None] | None = None,
                 duration: float | None = None, tensorboard: bool = False,
                 alpha: float | None = None):
        self.cfg, self.run = cfg, run
        self.counters = counters or Counters()
        self.history = run.read_evaluations()
        self.counters.evaluations = len(self.history)
        # the CFE of the evaluation whose weights best.pt holds (None: no best.pt yet)
        self.best_saved = (max(h["cfe"]["mean"] for h in self.history)
                           if self.history and (run.checkpoints / "best.pt").exists() else None)
        self.checkpoint_every_s = float(cfg.learning.checkpoint_interval_s)
        self.on_progress = on_progress
        self.started = self.last_save = time.monotonic()
        self.deadline = None if duration is None else self.started + duration
        self.duration = duration
        self.checkpointed_once = run.latest_checkpoint() is not None
        self.steps0, self.updates0 = self.counters.env_steps, self.counters.updates
        self.next_eval = self._next_eval_after(self.counters.updates)
        self.train_reward = self.train_cfe = self.epsilon = None
        self.stats: dict[str, float] = {}
        # the learner's temperature (a resumed one's from its checkpoint) until it next reports
        self.alpha = float(cfg.learning.alpha_init if alpha is None else alpha)
        self.tensorboard = None
        if tensorboard:
            from sagmcs.train.tensorboard import TensorBoardLog
            self.tensorboard = TensorBoardLog(run.path, self.counters.updates or None)

    # ------------------------------------------------------------------ acting and learning
    def acting_done(self, pending_episodes: int = 0) -> bool:
        """True once ``learning.episodes`` are played (counting ``pending_episodes`` being played
        now) or the ``duration`` is over."""
        if self.deadline is not None:
            return time.monotonic() >= self.deadline
        return self.counters.episodes + pending_episodes >= self.cfg.learning.episodes

    def progress(self) -> float:
        """Share of the run done, 0..1 (ε follows it)."""
        if self.deadline is not None:
            return min(1.0, (time.monotonic() - self.started) / self.duration)
        return min(1.0, self.counters.episodes / self.cfg.learning.episodes)

    def acted(self, episodes: int, env_steps: int, final_metrics: dict[str, np.ndarray] | None,
              epsilon: float | None) -> None:
        self.counters.episodes += int(episodes)
        self.counters.env_steps += int(env_steps)
        if final_metrics is not None and len(final_metrics["reward"]):
            self.train_reward = float(np.mean(final_metrics["reward"]))
            self.train_cfe = float(np.mean(final_metrics["cfe"]))
        if epsilon is not None:
            self.epsilon = float(epsilon)

    def learned(self, updates: int, weights_version: int, stats: dict[str, float] | None,
                alpha: float) -> None:
        """The learner's totals now (they only grow: a restarted learner resumes its checkpoint)."""
        self.counters.updates = max(self.counters.updates, int(updates))
        self.counters.weights_version = max(self.counters.weights_version, int(weights_version))
        self.stats = stats or self.stats
        self.alpha = float(alpha)

    # ------------------------------------------------------------------ evaluation
    def _next_eval_after(self, updates: int) -> int:
        interval = self.cfg.eval.interval_updates
        return (updates // interval + 1) * interval

    def take_evaluation(self) -> bool:
        """True (and the next one scheduled) when an evaluation is due now."""
        if self.counters.updates < self.next_eval or self.counters.weights_version <= 0:
            return False
        self.next_eval = self._next_eval_after(self.counters.updates)
        return True

    def record_evaluation(self, summary: dict[str, Any], weights_version: int,
                          save_policy: Callable[[dict[str, Any], str], bool | None]) -> dict[str, Any]:
        """Appends the evaluation of the weights of ``weights_version`` (``summary`` as
        :func:`sagmcs.env.metrics.summarize` gives it) and calls ``save_policy(record,
        "best.pt")`` when its CFE is at least that of the weights best.pt holds (and
        ``save_policy(record, "evaluated/u<updates>.pt")`` for every evaluation where
        ``eval.keep_policies``). ``save_policy`` writes those weights under ``checkpoints/`` and
        returns False when it could not (a distributed run's evaluator died meanwhile): the next
        evaluation then tries best.pt again, so a run never stays without best.pt because one
        save failed."""
        version = int(weights_version)
        c = self.counters
        record = {"step": c.env_steps, "episode": c.episodes, "updates": version,
                  "weights_version": version, "time": time.time(), **summary}
        c.evaluations += 1
        self.run.append_evaluation(record)
        self.history.append(record)
        if self.tensorboard is not None:
            self.tensorboard.evaluation(record)
        cfe = record["cfe"]["mean"]
        if self.cfg.eval.keep_policies:
            save_policy(record, evaluated_policy_name(version))
        better = self.best_saved is None or cfe >= self.best_saved
        if better and save_policy(record, "best.pt") is not False:
            self.best_saved = cfe
        if self.on_progress is not None:
            self.on_progress({"episode": c.episodes, "env_steps": c.env_steps,
                              "updates": c.updates, "evaluation": record})
        return record

    # ------------------------------------------------------------------ checkpoints and records
    def checkpoint_due(self) -> bool:
        """Every ``learning.checkpoint_interval_s``, and right after the first updates so that a run killed
        early can already be resumed."""
        return (time.monotonic() - self.last_save > self.checkpoint_every_s
                or (not self.checkpointed_once and self.counters.updates > 0))

    def checkpointed(self) -> None:
        self.last_save, self.checkpointed_once = time.monotonic(), True

    def training_row(self, **extra: Any) -> dict[str, Any]:
        c = self.counters
        elapsed = max(time.monotonic() - self.started, 1e-9)
        return {"episode": c.episodes, "env_steps": c.env_steps, "updates": c.updates,
                "weights_version": c.weights_version, "epsilon": self.epsilon,
                "train_reward": self.train_reward, "train_cfe": self.train_cfe,
                "env_steps_per_s": (c.env_steps - self.steps0) / elapsed,
                "updates_per_s": (c.updates - self.updates0) / elapsed,
                "eval_cfe": self.history[-1]["cfe"]["mean"] if self.history else None,
                "alpha": self.alpha, **extra, **self.stats}

    def record_training(self, progress_extra: dict[str, Any] | None = None,
                        before_report: Callable[[dict[str, Any]], None] | None = None,
                        **extra: Any) -> dict[str, Any]:
        """Appends one row to ``training.jsonl`` and reports it (with ``progress_extra``, which
        is not stored) to ``on_progress``; ``before_report(row)`` runs first (the metrics
        exporter, so that what a progress callback scrapes is this row's)."""
        row = self.training_row(**extra)
        if before_report is not None:
            before_report(row)
        self.run.append_training(row)
        if self.tensorboard is not None:
            self.tensorboard.training(row)
        if self.on_progress is not None:
            self.on_progress({**row, "evaluation": None, **(progress_extra or {})})
        return row

    # ------------------------------------------------------------------ the end
    def needs_final_evaluation(self) -> bool:
        return not self.history or self.history[-1]["updates"] != self.counters.weights_version

    def final_table(self) -> dict[str, dict[str, float]] | None:
        if not self.history:
            return None
        last = self.history[-1]
        return {k: last[k] for k in METRIC_NAMES + DIAGNOSTIC_NAMES if k in last}

    def result(self, interrupted: bool) -> TrainResult:
        if self.tensorboard is not None:
            self.tensorboard.close()
        return TrainResult(counters=self.counters, final=None if interrupted else self.final_table(),
                           history=self.history, interrupted=interrupted)


__all__ = ["Counters", "TrainResult", "TrainingLoop"]
