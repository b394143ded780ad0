"""The target network's values of sampled batches, computed outside the learner: a replay shard
computes them for the rows it sampled, from the target weights the learner hands over at each
target copy, and the learner's update skips that forward pass (DESIGN §4.1,
``services.shard_targets``). Values are of one target version; the learner uses them only
while that is its own.

    targets = TargetNetwork(cfg)
    targets.load(learner.target_weights(), learner.target_version)
    values = targets.values_of(batch, slice(None), learner.target_version)    # None: other version
    learner.update(batch, next_q=torch.from_numpy(values))
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from sagmcs.config import Config
from sagmcs.learning.learner import resolve_precision, target_q
from sagmcs.models import build_model
from sagmcs.replay import take_rows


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

    def values_of(self, batch: dict[str, Any], rows: slice, version: int) -> np.ndarray | None:
        """The target network's Q(s', ·) (float32) of ``batch``'s rows ``rows``, when it is
        target ``version``; else None."""
        if self.version != version:
            return None
        return target_q(self.model, take_rows(batch, rows), self.precision, self.device).numpy()
