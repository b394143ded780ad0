"""The batches a learner holds (DESIGN §4.1, ``services.shard_targets``): it samples chunks of
batches ahead; each held batch remembers which shard sampled which of its rows, so that the
learner can ask those shards for the target network's values of them a few batches before it
trains on it (``ReplayShard.target_values``: the rows go by reference, only the values come
back), and again for the new target after a target copy.

    held = hold(parts, deal_batches(answers, k))    # a collected chunk, dealt into k batches
    held[1].ask(learner.target_version)             # ahead of its turn
    next_q = held[1].values(learner.target_version, wait)    # its turn: the answer, or None
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import ray
import torch

from sagmcs.replay import block


@dataclass(frozen=True)
class Part:
    """One sample call's answer: ``rows`` rows from ``shard``, in the object store at ``ref``."""
    shard: Any
    ref: Any
    rows: int


@dataclass(frozen=True)
class Source:
    """Rows ``start:stop`` of a part: where some rows of a held batch came from."""
    shard: Any
    ref: Any
    start: int
    stop: int


def sources_of(parts: list[Part], batches: int) -> list[list[Source]]:
    """Per batch of ``deal_batches(answers, batches)``, the sources of its rows in order."""
    out: list[list[Source]] = []
    for j in range(batches):
        rows = [(part, block(part.rows, batches, j)) for part in parts]
        out.append([Source(part.shard, part.ref, r.start, r.stop) for part, r in rows
                    if r.stop > r.start])
    return out


class HeldBatch:
    """A sampled batch with the sources of its rows and, once asked, the shards' answers."""

    def __init__(self, batch: dict[str, Any], sources: list[Source] | None = None):
        self.batch = batch
        self.sources = sources or []
        self.asked: tuple[int, list] | None = None      # (target version, answers' refs)
        self.answer: tuple[int, torch.Tensor] | None = None  # (target version, its values)
        self.refused = False                             # a shard answered it lacks the target

    def coming(self, version: int) -> bool:
        """Whether its values of target ``version`` are at hand or asked for."""
        return any(x is not None and x[0] == version for x in (self.answer, self.asked))

    def ask(self, version: int) -> bool:
        """Asks the shards for target ``version``'s values of its rows, unless they are coming
        already or it has no sources; True when it asked."""
        if self.coming(version) or not self.sources:
            return False
        self.asked = (version, [s.shard.target_values.remote(s.ref, s.start, s.stop, version)
                                for s in self.sources])
        return True

    def values(self, version: int, wait: float) -> torch.Tensor | None:
        """Target ``version``'s values of the batch, if the shards' answers to it are in within
        ``wait`` s; else None."""
        if self.answer is not None and self.answer[0] == version:
            return self.answer[1]
        if self.asked is None or self.asked[0] != version:
            return None
        refs, self.asked = self.asked[1], None
        if len(ray.wait(refs, num_returns=len(refs), timeout=wait)[0]) < len(refs):
            return None
        try:
            answers = ray.get(refs, timeout=1.0)
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
            return None
        if any(a is None for a in answers):
            self.refused = True      # a shard without that target (restarted meanwhile)
            return None
        self.answer = (version, torch.from_numpy(np.concatenate(answers)))
        return self.answer[1]


def hold(parts: list[Part], batches: list[dict[str, Any]]) -> list[HeldBatch]:
    """The batches of a chunk joined from ``parts`` and split into ``len(batches)``, held."""
    return [HeldBatch(b, s) for b, s in zip(batches, sources_of(parts, len(batches)))]


__all__ = ["HeldBatch", "Part", "Source", "hold", "sources_of"]
