"""How a replay picks the transitions of a batch. A sampler maps (live transitions, batch size,
generator) to ``batch_size`` offsets into the live window, 0 being the oldest stored transition
and ``live − 1`` the newest; :meth:`CompactReplay.sample` renders whatever rows it is given.

    batch = replay.sample(256, rng, sampler=Recent(5_000))

Uniform sampling is the paper's (DESIGN §3); others (recency, prioritised, sequences of
consecutive steps for a recurrent burn-in) plug in with the same call."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Sampler(Protocol):
    def __call__(self, live: int, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """(batch_size,) integer offsets in [0, live)."""


def uniform(live: int, batch_size: int, rng: np.random.Generator) -> np.ndarray:
    """Every live transition equally likely, with replacement."""
    return rng.integers(0, live, batch_size)


@dataclass(frozen=True)
class Recent:
    """Uniform over the newest ``window`` transitions (over all of them while fewer are stored)."""

    window: int

    def __post_init__(self):
        if isinstance(self.window, bool) or int(self.window) != self.window or self.window < 1:
            raise ValueError(f"window: expected an integer >= 1, got {self.window!r}")

    def __call__(self, live: int, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        w = min(int(self.window), live)
        return live - w + rng.integers(0, w, batch_size)


__all__ = ["Recent", "Sampler", "uniform"]
