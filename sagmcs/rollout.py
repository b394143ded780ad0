"""Run whole episodes of a policy over batched envs: :func:`play_episodes` (the one acting loop
of training, rollout actors and benchmarks: it records compact episodes for replay) and
:func:`evaluate_policy` (final metrics on fixed seeds)."""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from sagmcs.config import Config
from sagmcs.core import Policy
from sagmcs.env.batched import SagMcsEnv
from sagmcs.env.metrics import DIAGNOSTIC_NAMES, METRIC_NAMES
from sagmcs.seeds import EVAL_BATCH, check_eval_seed

#: Episodes stepped together in one batched env.
MAX_BATCH = EVAL_BATCH


def play_episodes(env: SagMcsEnv, policy: Policy, seed: int | None, hidden_size: int = 0,
                  weights_version: int = 0, collector=None) -> tuple[list, dict[str, np.ndarray]]:
    """Plays one batch of E whole episodes from ``env.reset(seed)`` and returns them as compact
    episodes stamped with ``weights_version``, with the (E,) final metrics.

    The hidden state stored with each step is ``policy.hidden_numpy(E, U)`` when the policy has
    one (a recurrent network), zeros otherwise. ``collector`` (default a new
    :class:`sagmcs.replay.EpisodeCollector`) is what records the steps."""
    from sagmcs.replay import EpisodeCollector
    obs, info = env.reset(seed=seed)
    policy.reset()
    E, U = env.num_envs, env.num_agents
    own_hidden = getattr(policy, "hidden_numpy", None)

    def hidden():
        if not hidden_size:
            return None
        if own_hidden is not None:
            return own_hidden(E, U)
        return np.zeros((E, U, hidden_size), np.float32)

    collector = collector if collector is not None else EpisodeCollector(env, hidden_size)
    collector.start(info, hidden())
    truncated = np.zeros(E, dtype=bool)
    while not truncated.all():
        actions = policy.act(obs, info)
        obs, reward, _, truncated, info = env.step(actions)
        collector.add(actions, reward, info, hidden())
    return collector.finish(weights_version), info["final_metrics"]


def evaluate_policy(cfg: Config, make_policy: Callable[[SagMcsEnv], Policy], episodes: int,
                    seed: int, dropout: float | None = None, recorder_factory=None,
                    on_step: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Final metrics of ``episodes`` episodes, (episodes,) arrays keyed by METRIC_NAMES and
    DIAGNOSTIC_NAMES.

    Episodes run in batches of at most MAX_BATCH envs; batch b is seeded with ``seed + b``, so the
    same seed gives the same episodes. ``recorder_factory(env)`` is called with the first batch's
    env and its ``record(info)`` sees every step;
    ``on_step(n)`` is told after every batched step how many env steps it advanced."""
    if episodes < 1:
        raise ValueError(f"episodes: expected an integer >= 1, got {episodes}")
    check_eval_seed(seed, -(-episodes // MAX_BATCH))
    env_cfg = cfg.env if dropout is None else replace(cfg.env, comm_dropout=float(dropout))
    if not 0.0 <= env_cfg.comm_dropout <= 1.0:
        raise ValueError(f"dropout: must be a probability in [0, 1], got {env_cfg.comm_dropout}")
    results = {k: [] for k in METRIC_NAMES + DIAGNOSTIC_NAMES}
    done, batch = 0, 0
    while done < episodes:
        n = min(MAX_BATCH, episodes - done)
        env = SagMcsEnv(env_cfg, cfg.reward, num_envs=n, seed=seed + batch)
        policy = make_policy(env)
        obs, info = env.reset()
        policy.reset()
        rec = recorder_factory(env) if recorder_factory is not None and batch == 0 else None
        if rec is not None:
            rec.record(info)
        truncated = np.zeros(n, dtype=bool)
        while not truncated.all():
            obs, _, _, truncated, info = env.step(policy.act(obs, info))
            if rec is not None:
                rec.record(info)
            if on_step is not None:
                on_step(n)
        for k in results:
            results[k].append(info["final_metrics"][k])
        done += n
        batch += 1
    return {k: np.concatenate(v) for k, v in results.items()}
