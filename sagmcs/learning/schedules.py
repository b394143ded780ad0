"""Exploration schedules and action selection (DESIGN §3, paper §5.1)."""

from __future__ import annotations

import math

import numpy as np

#: Shape of the exponential decay of ε for stochastic policies: ε(1) = 0 exactly.
DECAY_RATE = 5.0


def epsilon_soft(progress: float, start: float, floor: float = 0.0) -> float:
    """ε-multinomial: starts at ``start`` and decays exponentially to ``floor`` (the paper: 0) at
    the end of training."""
    p = min(max(progress, 0.0), 1.0)
    shape = (math.exp(-DECAY_RATE * p) - math.exp(-DECAY_RATE)) / (1 - math.exp(-DECAY_RATE))
    return floor + (start - floor) * shape


def epsilon_greedy(progress: float, start: float, end: float, decay_fraction: float) -> float:
    """ε-greedy: exponential decay from ``start`` to ``end`` at ``decay_fraction`` of training,
    then constant."""
    p = min(max(progress, 0.0) / max(decay_fraction, 1e-12), 1.0)
    return start * (end / start) ** p if start > 0 and end > 0 else start + (end - start) * p


def sample_epsilon_multinomial(probs: np.ndarray, epsilon: float, rng: np.random.Generator,
                               guide: np.ndarray | None = None,
                               allowed: np.ndarray | None = None) -> np.ndarray:
    """With probability ε an exploratory action, else a sample from π; probs (..., A).

    The exploratory action is uniform, or ``guide`` where it is >= 0 (see
    :func:`station_guide`); with ``allowed`` (..., A) bool (the action shield) it is uniform over
    the allowed actions and a guide is followed only where it is allowed."""
    cdf = np.cumsum(probs, -1)
    u = rng.random(probs.shape[:-1] + (1,)) * cdf[..., -1:]
    sampled = (u > cdf).sum(-1)
    sampled = np.minimum(sampled, probs.shape[-1] - 1)
    return _explore(sampled, probs.shape[-1], epsilon, rng, guide, allowed)


def sample_epsilon_greedy(q: np.ndarray, epsilon: float, rng: np.random.Generator,
                          guide: np.ndarray | None = None,
                          allowed: np.ndarray | None = None) -> np.ndarray:
    """With probability ε an exploratory action (as above), else argmax Q; q (..., A)."""
    return _explore(q.argmax(-1), q.shape[-1], epsilon, rng, guide, allowed)


def station_guide(self_obs: np.ndarray, below: float) -> np.ndarray | None:
    """(E, U) full-thrust action toward the nearest station for UAVs with battery φ < ``below``,
    −1 elsewhere; None when ``below`` is 0. Reads only the agent's own observation (DESIGN §1.5:
    φ at index 4, then (Δx, Δy)/L to every station)."""
    if below <= 0:
        return None
    battery = self_obs[..., 4]
    delta = self_obs[..., 5:].reshape(self_obs.shape[:-1] + (-1, 2))
    nearest = (delta ** 2).sum(-1).argmin(-1)
    d = np.take_along_axis(delta, nearest[..., None, None], -2)[..., 0, :]
    sector = np.round(np.arctan2(d[..., 1], d[..., 0]) / (np.pi / 4)).astype(np.int64) % 8
    return np.where(battery < below, 9 + sector, -1)


def _explore(actions: np.ndarray, num_actions: int, epsilon: float,
             rng: np.random.Generator, guide: np.ndarray | None = None,
             allowed: np.ndarray | None = None) -> np.ndarray:
    if epsilon <= 0:
        return actions.astype(np.int64)
    if allowed is None:
        explore = rng.integers(0, num_actions, actions.shape)
    else:
        explore = np.where(allowed, rng.random(allowed.shape), -1.0).argmax(-1)
        if guide is not None:
            guide = np.where(np.take_along_axis(allowed, np.maximum(guide, 0)[..., None], -1)[..., 0],
                             guide, -1)
    if guide is not None:
        explore = np.where(guide >= 0, guide, explore)
    return np.where(rng.random(actions.shape) < epsilon, explore, actions).astype(np.int64)
