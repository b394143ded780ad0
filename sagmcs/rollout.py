"""Run whole episodes of a policy over batched envs and collect the final metrics."""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from sagmcs.config import Config
from sagmcs.core import Policy
from sagmcs.env.batched import SagMcsEnv
from sagmcs.env.metrics import DIAGNOSTIC_NAMES, METRIC_NAMES
from sagmcs.seeds import check_eval_seed

#: Episodes stepped together in one batched env.
MAX_BATCH = 64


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
