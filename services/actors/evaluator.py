"""The evaluator actor: evaluates the latest published weights on the run's fixed seeds with
``sagmcs.train.serial.evaluate_network`` (all the maths stays in sagmcs)."""

from __future__ import annotations

import os
from typing import Any

import ray

from sagmcs.env.metrics import summarize
from sagmcs.train.checkpoint import save_policy
from sagmcs.train.builder import evaluate_network
from services.actors.faults import FaultPoint
from services.actors.weights import EVALUATION, fetch_weights


@ray.remote(num_cpus=0.25, max_restarts=3, max_task_retries=0)
class EvaluatorActor:
    def __init__(self, cfg):
        import torch
        torch.set_num_threads(1)
        self.cfg = cfg
        self.version, self.alpha, self.weights = -1, None, None
        self.fault = FaultPoint("evaluator")
        FaultPoint("evaluator-start").tick()

    def pid(self) -> int:
        return os.getpid()

    def evaluate(self, store, episodes: int, seed: int,
                 dropout: float | None = None) -> dict[str, Any] | None:
        """{"weights_version", "summary"} of the latest weights in ``store`` (handed over per call,
        see ``RolloutActor.run``), or None before any publication."""
        self.fault.tick()
        found = fetch_weights(store, self.version, which=EVALUATION)
        if found is not None:
            self.version, self.alpha, self.weights = found
        if self.weights is None:
            return None
        results = evaluate_network(self.cfg, self.weights, self.alpha, int(episodes), int(seed),
                                   dropout=dropout)
        return {"weights_version": self.version, "summary": summarize(results), "pid": os.getpid()}

    def save_policy(self, path: str, card: dict[str, Any]) -> int:
        """Writes the weights of the last evaluation as a weights-only policy file at ``path`` (the
        run's best.pt); returns their version."""
        if self.weights is None:
            raise ValueError("save_policy: nothing evaluated yet")
        save_policy(path, self.cfg, self.weights, self.alpha,
                    {**card, "weights_version": self.version})
        return self.version


__all__ = ["EvaluatorActor"]
