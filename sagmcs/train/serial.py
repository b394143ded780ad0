"""The serial trainer: acting, storing, learning and evaluation in one process, no Ray.

Reads top to bottom like a CleanRL script. Hyper-parameters live in ``cfg.learning`` (one frozen
dataclass, a docstring per field). The same seed gives the same run.

    summary = train_serial(load_config("tiny"), run_dir="runs/tiny")
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from sagmcs.config import Config, ConfigError
from sagmcs.env.batched import SagMcsEnv
from sagmcs.env.metrics import DIAGNOSTIC_NAMES, METRIC_NAMES, summarize
from sagmcs.learning.actor import NetworkActor
from sagmcs.learning.demonstrations import Demonstrations
from sagmcs.learning.learner import make_learner
from sagmcs.models import build_model
from sagmcs.replay import CompactReplay, EpisodeCollector
from sagmcs.rollout import evaluate_policy
from sagmcs.seeds import episode_seed
from sagmcs.train import checkpoint as ckpt
from sagmcs.train.rundir import RunDir


@dataclass
class Counters:
    """What --resume continues."""

    episodes: int = 0
    env_steps: int = 0
    updates: int = 0
    weights_version: int = 0
    evaluations: int = 0


@dataclass
class TrainResult:
    counters: Counters
    final: dict[str, dict[str, float]] | None
    history: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False


def evaluate_network(cfg: Config, weights: dict[str, torch.Tensor], alpha: float,
                     episodes: int, seed: int, dropout: float | None = None,
                     recorder_factory=None, on_step=None) -> dict[str, np.ndarray]:
    """Final metrics of the greedy-free (ε = 0) policy given by ``weights`` on fixed seeds."""
    model = build_model(cfg.model, cfg.env)

    def make_actor(env: SagMcsEnv) -> NetworkActor:
        actor = NetworkActor(cfg, model, seed=seed, mode="eval")
        actor.load_weights(weights, version=0, alpha=alpha)
        return actor

    return evaluate_policy(cfg, make_actor, episodes, seed=seed, dropout=dropout,
                           recorder_factory=recorder_factory, on_step=on_step)


def train_serial(cfg: Config, run_dir: str | Path, resume: bool = False,
                 on_progress: Callable[[dict[str, Any]], None] | None = None,
                 checkpoint_every_s: float = 120.0) -> TrainResult:
    # ---------------------------------------------------------------- 1. setup
    ln, E = cfg.learning, cfg.services.envs_per_actor
    run = RunDir(run_dir)
    run.prepare(cfg, resume=resume)
    torch.manual_seed(ln.seed)
    rng = np.random.default_rng(ln.seed)
    learner = make_learner(cfg)
    actor = NetworkActor(cfg, build_model(cfg.model, cfg.env), seed=ln.seed + 1)
    hidden_size = getattr(learner.model, "hidden_size", 0)
    replay = CompactReplay(cfg.env, cfg.replay.capacity, hidden_size, seed=ln.seed + 2)
    counters = Counters()
    if resume and run.latest_checkpoint() is not None:
        _, payload = ckpt.load_checkpoint(run.latest_checkpoint(), expect=cfg)
        learner.load_state_dict(payload["learner"])
        counters = Counters(**payload["counters"])
        rng.bit_generator.state = payload["rng"]["numpy"]
        actor.rng.bit_generator.state = payload["rng"]["actor"]
        torch.set_rng_state(payload["rng"]["torch"])
    actor.load_weights(learner.policy_weights(), counters.weights_version, learner.temperature)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=E, seed=0)
    demo = Demonstrations(cfg, env, hidden_size, seed=ln.seed + 3)
    history = run.read_evaluations()

    def save(name: str = "latest.pt") -> None:
        ckpt.save_checkpoint(run.checkpoints / name, cfg, learner.state_dict(), vars(counters),
                             {"numpy": rng.bit_generator.state, "actor": actor.rng.bit_generator.state,
                              "torch": torch.get_rng_state()})

    def evaluate() -> dict[str, Any]:
        results = evaluate_network(cfg, learner.policy_weights(), learner.temperature,
                                   cfg.eval.episodes, cfg.eval.seed)
        record = {"step": counters.env_steps, "episode": counters.episodes,
                  "updates": counters.updates, "weights_version": counters.weights_version,
                  "time": time.time(), **summarize(results)}
        counters.evaluations += 1
        run.append_evaluation(record)
        history.append(record)
        if record["cfe"]["mean"] >= max(h["cfe"]["mean"] for h in history):
            save("best.pt")  # the best-evaluated policy so far, next to latest.pt
        return record

    stats: dict[str, float] = {}
    started = last_save = time.monotonic()
    checkpointed = run.latest_checkpoint() is not None
    steps_at_start, updates_at_start = counters.env_steps, counters.updates
    next_eval = (counters.updates // cfg.eval.interval_updates + 1) * cfg.eval.interval_updates
    interrupted = False
    owed = 0.0                        # updates the replay ratio asks for and not yet run
    try:
        while counters.episodes < ln.episodes:
            # ---------------------------------------------------------- 2. acting
            actor.set_progress(counters.episodes / ln.episodes)
            obs, info = env.reset(seed=episode_seed(ln.seed, counters.episodes // E))
            actor.reset()
            collector = EpisodeCollector(env, hidden_size)
            collector.start(info, actor.hidden_numpy(E, env.num_agents))
            for _ in range(cfg.env.episode_length):
                actions = demo.override(actor.act(obs, info), obs, info)
                obs, reward, _, _, info = env.step(actions)
                collector.add(actions, reward, info, actor.hidden_numpy(E, env.num_agents))
            ours = slice(demo.num_demo_envs, E)      # the policy's envs; the rest are demonstrations
            train_metrics = {k: v[ours] for k, v in info["final_metrics"].items()}

            # ---------------------------------------------------------- 3. storing
            own, _ = demo.split(collector.finish(counters.weights_version))
            for episode in own:
                replay.add(episode)
            counters.episodes += E
            counters.env_steps += E * cfg.env.episode_length

            # ---------------------------------------------------------- 4. learning
            if len(replay) >= max(cfg.replay.min_size, ln.batch_size) and demo.ready(ln.batch_size):
                owed += cfg.updates_per_episode * E        # the replay ratio, fractions carried over
                for _ in range(int(owed + 1e-9)):
                    owed -= 1
                    batch = (demo.sample(replay, ln.batch_size, rng, ln.n_step, ln.gamma)
                             if demo.enabled else
                             replay.sample(ln.batch_size, rng, ln.n_step, ln.gamma))
                    stats = learner.update(batch)
                    counters.updates += 1
                counters.weights_version = counters.updates
                actor.load_weights(learner.policy_weights(), counters.weights_version,
                                   learner.temperature)

            # ---------------------------------------------------------- 5. evaluation
            latest = None
            if counters.updates >= next_eval:
                latest = evaluate()
                next_eval = (counters.updates // cfg.eval.interval_updates + 1) * cfg.eval.interval_updates
            # every checkpoint_every_s, and the first one right after the first updates, so
            # that a run killed early can already be resumed
            if time.monotonic() - last_save > checkpoint_every_s or (
                    not checkpointed and counters.updates > 0):
                save()
                last_save, checkpointed = time.monotonic(), True

            elapsed = max(time.monotonic() - started, 1e-9)
            row = {"episode": counters.episodes, "env_steps": counters.env_steps,
                   "updates": counters.updates, "epsilon": actor.epsilon,
                   "train_reward": float(np.mean(train_metrics["reward"])),
                   "train_cfe": float(np.mean(train_metrics["cfe"])),
                   "env_steps_per_s": (counters.env_steps - steps_at_start) / elapsed,
                   "updates_per_s": (counters.updates - updates_at_start) / elapsed,
                   "eval_cfe": history[-1]["cfe"]["mean"] if history else None,
                   "alpha": learner.temperature, **stats}
            run.append_training(row)
            if on_progress is not None:
                on_progress({**row, "evaluation": latest})
    except KeyboardInterrupt:
        interrupted = True
    # ---------------------------------------------------------- 6. final checkpoint and table
    save()
    final = None
    if not interrupted:
        if not history or history[-1]["updates"] != counters.updates:
            evaluate()
        final = {k: history[-1][k] for k in METRIC_NAMES + DIAGNOSTIC_NAMES if k in history[-1]}
    return TrainResult(counters=counters, final=final, history=history, interrupted=interrupted)


def with_episodes(cfg: Config, episodes: int | None) -> Config:
    if episodes is None:
        return cfg
    if episodes < 1:
        raise ConfigError(f"--episodes: expected an integer >= 1, got {episodes}")
    return replace(cfg, learning=replace(cfg.learning, episodes=int(episodes)))


__all__ = ["train_serial", "evaluate_network", "Counters", "TrainResult", "with_episodes"]
