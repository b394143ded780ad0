"""The target network's values of sampled batches, computed outside the learner: a replay shard
computes them for the batches it renders, from the target weights the learner hands over at each
target copy, and the learner's update skips that forward pass (DESIGN §4.1,
``services.shard_targets``). Each row carries the target version it was computed with; the
learner uses them only while that is its own.

    targets = TargetNetwork(cfg)
    targets.load(learner.target_weights(), learner.target_version)
    batch = targets.annotate(replay.sample(256))   # + "target_q", "target_version" per row
    learner.update(batch, next_q=given_target_values(batch, learner.target_version))
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from sagmcs.config import Config
from sagmcs.learning.learner import resolve_precision, target_q
from sagmcs.models import build_model


class TargetNetwork:
    """A CPU copy of the learner's target network (same model, same precision setting)."""

    def __init__(self, cfg: Config):
        self.device = torch.device("cpu")
        self.precision = resolve_precision(cfg.learning.precision, self.device)
        self.model = build_model(cfg.model, cfg.env).requires_grad_(False)
        self.version: int | None = None

    def load(self, weights: dict[str, torch.Tensor], version: int) -> None:
        self.model.load_state_dict(weights)
        self.version = int(version)

    def annotate(self, batch: dict[str, Any]) -> dict[str, Any]:
        """``batch`` with ``target_q`` (the target network's Q(s', ·), float32) and
        ``target_version`` (int64, per row); unchanged before the first :meth:`load`."""
        if self.version is None:
            return batch
        values = target_q(self.model, batch, self.precision, self.device).numpy()
        rows = values.shape[0]
        return {**batch, "target_q": values, "target_version": np.full(rows, self.version, np.int64)}


def given_target_values(batch: dict[str, Any], version: int) -> torch.Tensor | None:
    """The batch's ``target_q`` as a tensor when every row was computed with target ``version``,
    else None (the learner then computes them)."""
    versions = batch.get("target_version")
    if versions is None or "target_q" not in batch or not (np.asarray(versions) == version).all():
        return None
    return torch.from_numpy(np.ascontiguousarray(batch["target_q"]))


def strip_target_values(batch: dict[str, Any]) -> dict[str, Any]:
    """``batch`` without the keys :meth:`TargetNetwork.annotate` adds."""
    return {k: v for k, v in batch.items() if k not in ("target_q", "target_version")}
