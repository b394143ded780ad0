"""Training and evaluation worlds come from disjoint seed ranges, by construction.

A world batch is generated from ``SeedSequence(seed)`` (``SagMcsEnv.reset(seed)``). Training
batches use seeds at or above ``TRAIN_SEED_BASE`` = 2³²; every evaluation (``eval.seed``,
``--seed`` of evaluate / compare / render, batch b of an evaluation using ``seed + b``) must stay
below it, so no held-out world can be a training world."""

from __future__ import annotations

import numpy as np

TRAIN_SEED_BASE = 2**32
#: Episodes an evaluation steps together in one batched env (seed + b for batch b).
EVAL_BATCH = 64


def episode_seed(seed: int, batch: int) -> int:
    """Seed of training batch ``batch`` of a run with ``learning.seed`` = ``seed``."""
    return TRAIN_SEED_BASE + int(np.random.SeedSequence([seed, batch, 0x5A6]).generate_state(1)[0])


def eval_batches(episodes: int) -> int:
    """How many batches (so seeds) an evaluation of ``episodes`` episodes uses."""
    return -(-int(episodes) // EVAL_BATCH)


def check_eval_seed(seed: int, batches: int = 1) -> None:
    """Raise ValueError unless evaluation seeds seed … seed + batches − 1 are all held out."""
    if int(seed) != seed or seed < 0 or seed + batches > TRAIN_SEED_BASE:
        raise ValueError(f"seed: evaluation seeds must be integers in [0, {TRAIN_SEED_BASE - batches}] "
                         f"(training worlds use seeds >= 2**32), got {seed}")
