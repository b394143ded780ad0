"""The few interfaces the rest of the project is written against.

The canonical acting loop, used by rollouts, evaluation and (later) the rollout actors:

    env = make_env(cfg, num_envs=E, seed=seed)         # a VectorEnv
    policy = make_policy("greedy", env)                # a Policy
    obs, info = env.reset()
    policy.reset()
    for t in range(cfg.env.episode_length):
        actions = policy.act(obs, info)                # (E, U) ints in 0..16
        obs, reward, terminated, truncated, info = env.step(actions)
    metrics = info["final_metrics"]                    # (E,) arrays: reward, cfe, coverage, ...
"""

from __future__ import annotations

import abc
from typing import Any, Protocol

import numpy as np

Obs = dict[str, np.ndarray]
Info = dict[str, Any]


class VectorEnv(Protocol):
    """E batched multi-agent envs stepped together; all truncate together, no autoreset."""

    num_envs: int
    num_agents: int

    def reset(self, seed: int | None = None) -> tuple[Obs, Info]: ...

    def step(self, actions: np.ndarray) -> tuple[Obs, np.ndarray, np.ndarray, np.ndarray, Info]: ...


class Policy(abc.ABC):
    """Maps a batched observation to (E, U) actions. Stateful policies clear memory in reset()."""

    def reset(self) -> None:
        """Called after every env.reset(): start of a new batch of episodes."""

    @abc.abstractmethod
    def act(self, obs: Obs, info: Info) -> np.ndarray:
        """(E, U) int actions for the current observations."""


class Learner(abc.ABC):
    """Turns sampled batches into parameter updates. The canonical learning loop:

        learner = make_learner(cfg)
        while training:
            stats = learner.update(replay.sample(batch_size))
            if learner.updates % publish_every == 0:
                actors.load_weights(learner.policy_weights(), version=learner.updates)
    """

    updates: int

    @abc.abstractmethod
    def update(self, batch: dict[str, Any]) -> dict[str, float]:
        """One gradient step; returns scalar statistics (loss, alpha, entropy, …)."""

    @abc.abstractmethod
    def policy_weights(self) -> dict[str, Any]:
        """A copy of the acting network's weights."""

    def evaluation_weights(self) -> dict[str, Any]:
        """A copy of the weights evaluations score and checkpoints keep as the policy: the acting
        network's, unless the learner averages them (``learning.policy_average``)."""
        return self.policy_weights()

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: networks, target, optimisers, temperature, counters."""

    @abc.abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    def set_progress(self, progress: float) -> None:
        """The share of training done, 0..1 (the learning-rate schedule follows it)."""
        ln = self.cfg.learning
        scale = 1.0 - (1.0 - ln.lr_final_fraction) * min(max(progress, 0.0), 1.0)
        if ln.lr_drop_at < 1.0 and progress >= ln.lr_drop_at:
            scale *= ln.lr_drop_factor
        for optimizer, lr in self.scheduled_optimizers():
            for group in optimizer.param_groups:
                group["lr"] = lr * scale

    @property
    def group_wait_s(self) -> float:
        """Seconds this learner has waited for its learner group's gradient averaging (for the
        all-reduce and for slower ranks); 0 outside a group."""
        return 0.0

    def scheduled_optimizers(self) -> list[tuple[Any, float]]:
        """(optimizer, base learning rate) pairs that :meth:`set_progress` scales."""
        return []
