"""The batches a learner holds (DESIGN §4.1, ``services.shard_targets``): it samples chunks ahead,
so at a target copy it still holds batches whose target values the shards computed with the old
target. Each held batch remembers which shard rendered which of its rows, and the learner asks
those shards for the new target's values of them (``ReplayShard.target_values``; the rows go by
reference, only the values come back) instead of computing them itself.

    held = hold(parts, batches)              # a collected chunk, split into its batches
    for h in held_batches:                   # before each update: the stale ones, asked again
        h.ask(learner.target_version)
    next_q = h.values(learner.target_version, wait)      # its turn: given, answered or None
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import ray
import torch

from sagmcs.learning.targets import given_target_values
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
        versions = batch.get("target_version")
        self.version = int(versions[0]) if versions is not None and len(versions) \
            and "target_q" in batch and (versions == versions[0]).all() else None

    def coming(self, version: int) -> bool:
        """Whether its values of target ``version`` are at hand or asked for."""
        return self.version == version or (self.asked is not None and self.asked[0] == version)

    def ask(self, version: int) -> bool:
        """Asks the shards for target ``version``'s values of its rows, unless they are coming
        already or it has no sources; True when it asked."""
        if self.coming(version) or not self.sources:
            return False
        self.asked = (version, [s.shard.target_values.remote(s.ref, s.start, s.stop, version)
                                for s in self.sources])
        return True

    def values(self, version: int, wait: float) -> torch.Tensor | None:
        """Target ``version``'s values of the batch: the ones it came with, else the shards'
        answers if they come within ``wait`` s; None when neither is there."""
        given = given_target_values(self.batch, version) if self.version == version else None
        if given is not None or self.asked is None or self.asked[0] != version:
            return given
        refs, self.asked = self.asked[1], None
        if len(ray.wait(refs, num_returns=len(refs), timeout=wait)[0]) < len(refs):
            return None
        try:
            answers = ray.get(refs, timeout=1.0)
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
            return None
        if any(a is None for a in answers):
            return None          # a shard without that target (restarted meanwhile)
        values = np.concatenate(answers)
        self.batch = {**self.batch, "target_q": values,
                      "target_version": np.full(len(values), version, np.int64)}
        self.version = version
        return torch.from_numpy(values)


def hold(parts: list[Part], batches: list[dict[str, Any]]) -> list[HeldBatch]:
    """The batches of a chunk joined from ``parts`` and split into ``len(batches)``, held."""
    return [HeldBatch(b, s) for b, s in zip(batches, sources_of(parts, len(batches)))]


__all__ = ["HeldBatch", "Part", "Source", "hold", "sources_of"]
