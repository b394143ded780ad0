"""``replay`` benchmark (DESIGN §5): bytes per stored env step against full observations, insert
rate and rendered-batch latency. Returns a plain dict; never asserted on in tests."""

from __future__ import annotations

import time

import numpy as np

from sagmcs.config import Config, EnvConfig
from sagmcs.env.batched import SagMcsEnv, resolve_config
from sagmcs.policies import RandomPolicy
from sagmcs.replay.episode import EpisodeCollector
from sagmcs.replay.storage import CompactReplay, full_obs_bytes_per_step
from sagmcs.rollout import play_episodes


class _TimedCollector(EpisodeCollector):
    """The collector, timing its own calls (``spent`` seconds)."""

    spent = 0.0

    def _timed(self, call, *args, **kw):
        t0 = time.perf_counter()
        try:
            return call(*args, **kw)
        finally:
            self.spent += time.perf_counter() - t0

    def start(self, *args, **kw):
        return self._timed(super().start, *args, **kw)

    def add(self, *args, **kw):
        return self._timed(super().add, *args, **kw)

    def finish(self, *args, **kw):
        return self._timed(super().finish, *args, **kw)


class _RandomWithHidden(RandomPolicy):
    """Uniform random actions and random hidden states in [−1, 1], like a recurrent network's."""

    def hidden_numpy(self, E: int, U: int) -> np.ndarray:
        return self.rng.uniform(-1, 1, (E, U, self.hidden_size)).astype(np.float32)


def collect_random(cfg: Config, num_envs: int, hidden_size: int, seed: int = 0,
                   hidden_dtype="float16"):
    """One batch of episodes played by :func:`sagmcs.rollout.play_episodes` with uniform random
    actions and random hidden states. Returns (episodes, seconds spent inside the collector)."""
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=seed)
    policy = _RandomWithHidden(env, seed=seed)
    policy.hidden_size = hidden_size
    collector = _TimedCollector(env, hidden_size, hidden_dtype=hidden_dtype)
    episodes, _ = play_episodes(env, policy, seed, hidden_size, collector=collector)
    return episodes, collector.spent


def bench_replay(env_cfg: str | Config | EnvConfig, hidden_size: int, batch_size: int,
                 capacity_steps: int | None = None, num_envs: int = 8, sample_repeats: int = 20,
                 seed: int = 0, hidden_dtype="float16") -> dict:
    """Fill a replay to capacity with random episodes, then insert one more ring turn (every insert
    evicting: ``inserts_*`` are this steady state; ``first_fill_*`` includes first-touch page faults
    of the preallocated ring), then time rendered batches of ``batch_size``.

    ``capacity_steps`` defaults to the config's ``replay.capacity``."""
    cfg = resolve_config(env_cfg)
    capacity = cfg.replay.capacity if capacity_steps is None else int(capacity_steps)
    episodes, collect_s = collect_random(cfg, num_envs, hidden_size, seed, hidden_dtype)
    T = cfg.env.episode_length
    replay = CompactReplay(cfg.env, capacity, hidden_size, seed=seed, hidden_dtype=hidden_dtype)

    # First fill (touches freshly allocated pages), then one more ring turn at steady state
    # (every insert evicts).
    n_fill = max(len(episodes), -(-capacity // T))
    t0 = time.perf_counter()
    for i in range(n_fill):
        replay.add(episodes[i % len(episodes)])
    fill_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(n_fill):
        replay.add(episodes[i % len(episodes)])
    insert_s = time.perf_counter() - t0

    replay.sample(min(batch_size, len(replay)))  # warm-up (JIT of the indexed kernel)
    times = []
    for _ in range(sample_repeats):
        t0 = time.perf_counter()
        replay.sample(batch_size)
        times.append(time.perf_counter() - t0)
    times = np.asarray(times) * 1e3

    ckpt_bytes, ckpt_s = _checkpoint_cost(replay)
    per_10k = 1e4 / len(replay)
    bps = replay.bytes_per_step()
    full = full_obs_bytes_per_step(cfg.env)
    return {
        "preset": cfg.preset, "hidden_size": hidden_size, "hidden_dtype": str(np.dtype(hidden_dtype)),
        "batch_size": batch_size, "capacity_steps": capacity, "stored_steps": len(replay),
        "stored_episodes": replay.num_episodes,
        "bytes_per_step": bps, "full_obs_bytes_per_step": full, "ratio": bps / full,
        "nbytes": replay.nbytes(),
        "inserts_episodes_per_s": n_fill / insert_s,
        "inserts_steps_per_s": n_fill * T / insert_s,
        "first_fill_episodes_per_s": n_fill / fill_s,
        "collect_overhead_us_per_env_step": 1e6 * collect_s / (num_envs * T),
        "sample_ms": float(np.median(times)), "sample_ms_min": float(times.min()),
        "sample_ms_max": float(times.max()),
        "checkpoint_mib_per_10k_steps": ckpt_bytes * per_10k / 2**20,
        "checkpoint_save_s_per_10k_steps": ckpt_s * per_10k,
    }


def _checkpoint_cost(replay: CompactReplay) -> tuple[int, float]:
    """Bytes and seconds of writing the replay's state into a checkpoint file, as the trainers
    do (``state_dict`` and ``torch.save`` through an atomic write, fsync included)."""
    import tempfile
    from pathlib import Path

    import torch

    from sagmcs.files import atomic_write
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "replay.pt"
        t0 = time.perf_counter()
        atomic_write(path, lambda f: torch.save({"replay": replay.state_dict()}, f))
        return path.stat().st_size, time.perf_counter() - t0
