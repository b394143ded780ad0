"""The serial trainer: acting, storing, learning and evaluation in one process, no Ray.

Reads top to bottom like a CleanRL script. Hyper-parameters live in ``cfg.learning`` (one frozen
dataclass, a docstring per field). The same seed gives the same run.

    summary = train_serial(load_config("tiny"), run_dir="runs/tiny")
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from sagmcs.config import Config
from sagmcs.env.metrics import summarize
from sagmcs.learning.demonstrations import Demonstrations
from sagmcs.rollout import play_episodes
from sagmcs.seeds import episode_seed
from sagmcs.train import checkpoint as ckpt
from sagmcs.train.builder import Builder, evaluate_network
from sagmcs.train.loop import Counters, TrainingLoop, TrainResult, stop_deferred
from sagmcs.train.rundir import RunDir


def train_serial(cfg: Config, run_dir: str | Path, resume: bool = False,
                 on_progress: Callable[[dict[str, Any]], None] | None = None,
                 tensorboard: bool = False) -> TrainResult:
    """Trains ``cfg`` into ``run_dir`` (``resume``: continue it from ``latest.pt``);
    ``tensorboard`` also writes the curves to ``run_dir/tensorboard``."""
    # ---------------------------------------------------------------- 1. setup
    E, T = cfg.services.envs_per_actor, cfg.env.episode_length
    run = RunDir(run_dir)
    run.prepare(cfg, resume=resume)
    parts = SerialParts(cfg, run, resume)
    counters = parts.counters
    loop = TrainingLoop(cfg, run, counters, on_progress, tensorboard=tensorboard,
                        alpha=parts.learner.temperature)
    interrupted, boundary = False, None
    try:
        while not loop.acting_done():
            # ---------------------------------------------------------- 2. acting
            # a stop while acting drops the batch: the checkpoint is of the boundary before it
            boundary = parts.acting_rng_state()
            parts.actor.set_progress(loop.progress())
            episodes, final = play_episodes(parts.env, parts.policy,
                                            episode_seed(cfg.learning.seed, counters.episodes // E),
                                            parts.hidden_size, counters.weights_version)
            with stop_deferred():          # a stop from here on is taken at the next boundary
                boundary = None
                # ------------------------------------------------------ 3. storing
                loop.acted(E, E * T, parts.store(episodes, final), parts.actor.epsilon)
                # ------------------------------------------------------ 4. learning
                due = parts.updates_due()
                parts.learner.set_progress(loop.progress())
                for _ in range(due):
                    stats = parts.learner.update(parts.sample())
                    loop.learned(parts.learner.updates, parts.learner.updates, stats,
                                 parts.learner.temperature)
                if due:
                    parts.publish()
                # ------------------------------------------------------ 5. evaluation, checkpoint
                if loop.take_evaluation():
                    loop.record_evaluation(parts.evaluate(), counters.weights_version, parts.save_policy)
                if loop.checkpoint_due():
                    parts.save()
                    loop.checkpointed()
                loop.record_training()
    except KeyboardInterrupt:
        interrupted = True
        if boundary is not None:       # stopped while acting: the batch is dropped
            parts.restore_acting_rng_state(boundary)
    # ---------------------------------------------------------- 6. final checkpoint and table
    parts.save()
    if not interrupted and loop.needs_final_evaluation():
        loop.record_evaluation(parts.evaluate(), counters.weights_version, parts.save_policy)
        parts.save()               # with the final evaluation counted
    return loop.result(interrupted)


class SerialParts:
    """The serial trainer's components: learner, acting network, env batch, replay with its rate
    limiter, demonstrations and RNG streams; restored from ``latest.pt`` on resume."""

    def __init__(self, cfg: Config, run: RunDir, resume: bool):
        ln = cfg.learning
        self.cfg, self.run = cfg, run
        builder = Builder(cfg)
        torch.manual_seed(ln.seed)
        self.rng = np.random.default_rng(ln.seed)
        self.learner = builder.make_learner()
        self.actor = builder.make_actor(seed=ln.seed + 1)
        self.hidden_size = builder.recurrent_size
        self.replay = builder.make_replay(cfg.replay.capacity, seed=ln.seed + 2)
        self.ratio = builder.make_rate_limiter()    # asked after every inserted batch
        self.env = builder.make_env()
        self.demo = Demonstrations(cfg, self.env, self.hidden_size, seed=ln.seed + 3)
        self.counters = _restore(cfg, run, self) if resume else Counters()
        self.policy = self.demo.wrap(self.actor)
        self.publish()

    def store(self, episodes: list, final: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Adds the policy's episodes to the replay (demonstrations to theirs); returns the final
        metrics of the policy's envs."""
        own, _ = self.demo.split(episodes)
        for episode in own:
            self.replay.add(episode)
            self.ratio.inserted += episode.num_steps
        ours = slice(self.demo.num_demo_envs, self.env.num_envs)
        return {k: v[ours] for k, v in final.items()}

    def updates_due(self) -> int:
        """Updates that ``replay.samples_per_insert`` allows now."""
        batch = self.cfg.learning.batch_size
        return self.ratio.samples_due(len(self.replay), batch) if self.demo.ready(batch) else 0

    def sample(self) -> dict[str, Any]:
        ln = self.cfg.learning
        self.ratio.sampled += ln.batch_size
        if self.demo.enabled:
            return self.demo.sample(self.replay, ln.batch_size, self.rng, ln.n_step, ln.gamma)
        return self.replay.sample(ln.batch_size, self.rng, ln.n_step, ln.gamma)

    def publish(self) -> None:
        """The acting network takes the learner's weights (version = updates)."""
        self.counters.weights_version = max(self.counters.weights_version, self.learner.updates)
        self.actor.load_weights(self.learner.policy_weights(), self.counters.weights_version,
                                self.learner.temperature)

    def evaluate(self) -> dict[str, Any]:
        results = evaluate_network(self.cfg, self.learner.evaluation_weights(),
                                   self.learner.temperature, self.cfg.eval.episodes,
                                   self.cfg.eval.seed)
        return summarize(results)

    def acting_rng_state(self) -> dict[str, Any]:
        """What acting draws from (the env re-seeds itself from the counters every batch)."""
        return {"actor": self.actor.rng.bit_generator.state, "torch": torch.get_rng_state()}

    def restore_acting_rng_state(self, state: dict[str, Any]) -> None:
        self.actor.rng.bit_generator.state = state["actor"]
        torch.set_rng_state(state["torch"])

    def save(self, name: str = "latest.pt") -> None:
        """latest.pt at a boundary between acting batches: learner, counters, RNG streams,
        replay ratio and (``learning.checkpoint_replay``) the replays' contents."""
        replay = None
        if self.cfg.learning.checkpoint_replay:
            replay = {"replay": self.replay.state_dict()}
            if self.demo.enabled:
                replay["demo"] = self.demo.replay.state_dict()
        ckpt.save_training_state(self.run.checkpoints / name, self.cfg, self.learner,
                                 vars(self.counters), self.rng,
                                 {"actor": self.actor.rng.bit_generator.state},
                                 replay_ratio=self.ratio.state_dict(), replay=replay)

    def save_policy(self, record: dict[str, Any], name: str) -> None:
        """checkpoints/``name`` (best.pt …): a weights-only policy of the evaluated weights, as a
        distributed run's."""
        card = {"counters": dict(vars(self.counters)), "evaluation": record,
                "weights_version": self.counters.weights_version}
        ckpt.save_policy(self.run.checkpoints / name, self.cfg,
                         self.learner.evaluation_weights(), self.learner.temperature, card)


def _restore(cfg: Config, run: RunDir, parts: SerialParts) -> Counters:
    """Loads ``latest.pt`` into the learner, the RNG streams, the replay ratio and the replays;
    a checkpoint without a replay (older, or ``learning.checkpoint_replay=false``) resumes with
    an empty one and says so in one line."""
    path = run.latest_checkpoint()
    _, payload = ckpt.load_checkpoint(path, expect=cfg)
    counters = Counters(**ckpt.restore_training_state(payload, parts.learner, parts.rng))
    if "actor" in payload["rng"]:       # a distributed run's checkpoint has no serial actor
        parts.actor.rng.bit_generator.state = payload["rng"]["actor"]
    parts.ratio.load_state_dict(payload.get("replay_ratio") or {
        "inserted": counters.env_steps, "sampled": counters.updates * cfg.learning.batch_size})
    replay = payload.get("replay") or {}
    if "replay" in replay:
        parts.replay.load_state_dict(replay["replay"])
        if parts.demo.enabled and "demo" in replay:
            parts.demo.replay.load_state_dict(replay["demo"])
    elif counters.env_steps:
        print(f"sagmcs: notice: {path} holds no replay (an older checkpoint, or "
              "learning.checkpoint_replay=false): it refills from scratch", file=sys.stderr)
    return counters


__all__ = ["train_serial", "SerialParts"]
