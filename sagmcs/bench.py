"""Benchmarks behind ``sagmcs bench …``. Each returns a plain dict (the --json output)."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

from sagmcs.config import Config
from sagmcs.env.batched import SagMcsEnv
from sagmcs.env.physics import NUM_ACTIONS


def pin_to_one_core() -> int | None:
    """Restrict this process to a single CPU (the benchmark's "one core"); returns it."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def machine_info() -> dict[str, str]:
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        commit = ""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": str(os.cpu_count()), "python": platform.python_version(),
            "commit": commit or "unknown"}


def bench_env(cfg: Config, num_envs: int, episodes: int = 3, seed: int = 0) -> dict[str, float]:
    """Env steps/s over whole episodes (reset included) with random actions and every
    observation produced, after one warm-up episode."""
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=seed)
    T, U = cfg.env.episode_length, cfg.env.num_uavs
    actions = np.random.default_rng(seed).integers(0, NUM_ACTIONS, (T, num_envs, U))

    def episode():
        env.reset()
        for t in range(T):
            env.step(actions[t])

    episode()  # warm-up: JIT compilation and allocator
    start = time.perf_counter()
    for _ in range(episodes):
        episode()
    elapsed = time.perf_counter() - start
    steps = episodes * T * num_envs
    return {"num_envs": num_envs, "env_steps_per_s": steps / elapsed,
            "agent_steps_per_s": steps * U / elapsed, "seconds": elapsed, "env_steps": steps}
