"""``replay`` benchmark (DESIGN §5): bytes per stored env step against full observations, insert
rate and rendered-batch latency. Returns a plain dict; never asserted on in tests."""

from __future__ import annotations

import time

import numpy as np

from sagmcs.config import Config, EnvConfig
from sagmcs.env.batched import SagMcsEnv, resolve_config
from sagmcs.env.physics import NUM_ACTIONS
from sagmcs.replay.episode import EpisodeCollector
from sagmcs.replay.storage import CompactReplay, full_obs_bytes_per_step


def collect_random(cfg: Config, num_envs: int, hidden_size: int, seed: int = 0,
                   hidden_dtype="float16"):
    """One batch of episodes with uniform random actions and random hidden states in [−1, 1].
    Returns (episodes, seconds spent inside the collector)."""
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=seed)
    rng = np.random.default_rng(seed)
    E, U, H = num_envs, cfg.env.num_uavs, hidden_size
    hid = (lambda: rng.uniform(-1, 1, (E, U, H)).astype(np.float32)) if H else (lambda: None)
    collector = EpisodeCollector(env, H, hidden_dtype=hidden_dtype)
    _, info = env.reset()
    h = hid()
    spent = time.perf_counter()
    collector.start(info, h)
    spent = time.perf_counter() - spent
    for _ in range(cfg.env.episode_length):
        actions = rng.integers(0, NUM_ACTIONS, (E, U))
        _, reward, _, _, info = env.step(actions)
        h = hid()
        t0 = time.perf_counter()
        collector.add(actions, reward, info, h)
        spent += time.perf_counter() - t0
    t0 = time.perf_counter()
    episodes = collector.finish(weights_version=0)
    spent += time.perf_counter() - t0
    return episodes, spent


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
    }
