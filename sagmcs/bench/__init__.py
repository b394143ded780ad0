"""Benchmarks behind ``sagmcs bench …``. Each returns a plain dict (the --json output)."""

from __future__ import annotations

import itertools
import os
import platform
import subprocess
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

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
        changed = subprocess.run(["git", "-C", str(root), "diff", "--quiet", "HEAD", "--"],
                                 capture_output=True, timeout=5).returncode == 1
        if commit and changed:        # a figure of code that no commit holds says so
            commit += "+changes"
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
    import torch
    return {"cpu": cpu, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "cores": str(os.cpu_count()), "python": platform.python_version(),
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


# ----------------------------------------------------------------------------- learning benches

def _time(fn, min_seconds: float = 1.0, min_calls: int = 3) -> float:
    """Seconds per call of fn after one warm-up call."""
    fn()
    calls, start = 0, time.perf_counter()
    while calls < min_calls or time.perf_counter() - start < min_seconds:
        fn()
        calls += 1
    return (time.perf_counter() - start) / calls


#: The fp32 matmul peak (GFLOP/s) that ``*_updates_per_s_normalised`` figures are scaled to: a
#: core of the AVX2 EPYC VM, where the paper-world issue set its goal of 2.0 updates/s.
REFERENCE_PEAK_GFLOPS = 60.0


def matmul_peak(precisions: tuple[str, ...] = ("fp32", "bf16"), size: int = 2048,
                probe: int = 256) -> dict[str, float]:
    """Achieved GFLOP/s of a size² matmul in each of ``precisions`` on this machine, now. A
    precision the CPU only emulates (bf16 on AVX2: ~0.3 GFLOP/s, a minute per 2048² call) is
    timed at the probe size instead, which already says it is no peak."""
    import torch
    dtypes = {"fp32": torch.float32, "bf16": torch.bfloat16}
    out = {}
    for name in precisions:
        for n in (probe, size):
            a = torch.randn(n, n, dtype=dtypes[name])
            b = torch.randn(n, n, dtype=dtypes[name])
            per_call = _time(lambda: a @ b, 0.5 if n == size else 0.05, 3 if n == size else 1)
            out[name] = 2 * n ** 3 / per_call / 1e9
            if per_call * (size / probe) ** 3 > 2.0:
                break
    return out


def _sample_batch_source(cfg: Config, hidden_size: int, episodes: int = 4,
                         policy: tuple[dict[str, Any], float] | None = None):
    """A replay filled with a few episodes of ``cfg`` flown by a random policy, or by ``policy``
    ((weights, α) of a checkpoint, flown as evaluations fly it: ε = 0)."""
    from sagmcs.policies import RandomPolicy
    from sagmcs.replay import CompactReplay
    from sagmcs.rollout import play_episodes
    from sagmcs.train.builder import Builder
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=episodes, seed=0)
    if policy is None:
        pilot = RandomPolicy(env, seed=0)
    else:
        pilot = Builder(cfg).make_actor(0, mode="eval")
        pilot.load_weights(policy[0], version=0, alpha=policy[1])
    played, _ = play_episodes(env, pilot, None, hidden_size)
    replay = CompactReplay(cfg.env, episodes * cfg.env.episode_length, hidden_size, seed=0)
    for episode in played:
        replay.add(episode)
    return replay


def _precisions(out: dict[str, Any], device) -> list[tuple[str, bool]]:
    """(name, autocast on) of the precisions to time on ``device``: fp32, and bf16 where it is
    native; ``out`` records whether bf16 was timed and, where not, why (an AVX2-only CPU)."""
    from sagmcs.learning.learner import bf16_missing, native_bf16
    out["bf16_supported"] = native_bf16(device)
    if not out["bf16_supported"]:
        out["bf16_unsupported"] = bf16_missing(device)
    return [("fp32", False)] + ([("bf16", True)] if out["bf16_supported"] else [])


def bench_inference(cfg: Config, num_envs: int) -> dict[str, float]:
    """Agent-forwards/s of the acting network for num_envs·U agents in one pass."""
    import torch

    from sagmcs.models import build_model, obs_to_torch
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=0)
    obs, info = env.reset()
    model = build_model(cfg.model, cfg.env).eval()
    inp = obs_to_torch(obs, info["adjacency"])
    hidden = model.initial_hidden(num_envs, env.num_agents) if getattr(model, "hidden_size", 0) else None
    agents = num_envs * env.num_agents
    out = {"num_envs": num_envs, "agents_per_forward": agents, "threads": torch.get_num_threads()}
    for name, enabled in _precisions(out, torch.device("cpu")):
        def forward():
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=enabled):
                model(inp, hidden)
        out[f"{name}_agent_forwards_per_s"] = agents / _time(forward)
    return out


def bench_learner(cfg: Config, seconds: float = 3.0, local_cnn: str = "sparse",
                  policy_from: str | None = None) -> dict[str, float]:
    """Updates/s at the preset's batch size and the GFLOP/s they achieve, fp32 and bf16,
    next to this machine's matmul peak measured in the same run, and each rate normalised to a
    machine of REFERENCE_PEAK_GFLOPS fp32 (updates/s × 60 ÷ the fp32 peak; bf16's too, so that
    its figure says what the bf16 hardware adds). The fp32 peak that normalises a precision's
    rate is the mean of one measured just before its timed updates and one just after
    (``fp32_peak_around_<precision>_gflops``): a VM whose speed wanders moves both alike.
    ``local_cnn``: "sparse" (the model's own path, :mod:`sagmcs.models.sparse_local`, where it
    applies) or "dense" (the plain layers, to compare); the report says which ran and the share
    of the local CNN's positions that are active in the timed batches. The batches come from
    random-policy episodes, or from episodes flown by the policy of checkpoint ``policy_from``
    (a trained policy's windows hold other shares of active positions)."""
    import torch

    from sagmcs.learning.learner import learner_device, resolve_precision
    from sagmcs.models import sparse_local
    ln = cfg.learning
    runs_as = resolve_precision(ln.precision, learner_device(ln.device))
    out: dict[str, float] = {"batch_size": ln.batch_size, "threads": torch.get_num_threads(),
                             "precision": f"{ln.precision} → {runs_as}", "local_cnn": local_cnn}
    policy = None
    if policy_from is not None:
        from sagmcs.train.checkpoint import load_checkpoint, policy_state
        _, payload = load_checkpoint(policy_from, expect=cfg)
        policy = (policy_state(payload), float(payload["learner"].get("alpha", 0.1)))
        out["batches_from"] = str(policy_from)
    else:
        out["batches_from"] = "random policy"
    precisions = [name for name, _ in _precisions(out, learner_device(ln.device))]
    previous, sparse_local.ENABLED = sparse_local.ENABLED, local_cnn == "sparse"
    calls = sparse_local.computed
    try:
        _time_precisions(cfg, precisions, seconds, out, policy)
    finally:
        sparse_local.ENABLED = previous
    if local_cnn == "sparse" and sparse_local.computed == calls:
        out["local_cnn"] = "dense (the sparse path does not apply to this model or device)"
    for name, value in matmul_peak(tuple(p for p in precisions if p != "fp32")).items():
        out[f"{name}_matmul_peak_gflops"] = value
    out["fp32_matmul_peak_gflops"] = float(np.mean(
        [out[f"fp32_peak_around_{name}_gflops"] for name in precisions]))
    for name in precisions:
        out[f"{name}_updates_per_s_normalised"] = (out[f"{name}_updates_per_s"] * REFERENCE_PEAK_GFLOPS
                                                   / out[f"fp32_peak_around_{name}_gflops"])
    return out


def _time_precisions(cfg: Config, precisions: list[str], seconds: float, out: dict[str, Any],
                     policy: tuple[dict[str, Any], float] | None = None) -> None:
    """bench_learner's timed updates, one learner per precision, into ``out``."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from sagmcs.learning.learner import make_learner
    from sagmcs.models import sparse_local
    for name in precisions:
        run_cfg = replace(cfg, learning=replace(cfg.learning, precision=name))
        learner = make_learner(run_cfg)
        replay = _sample_batch_source(run_cfg, getattr(learner.model, "hidden_size", 0),
                                      policy=policy)
        rng = np.random.default_rng(0)
        # a new batch for every update, as in training (the allocator's behaviour differs from
        # one reused batch's: docs/benchmarks.md)
        batches_list = [replay.sample(cfg.learning.batch_size, rng) for _ in range(8)]
        batches = itertools.cycle(batches_list)
        with FlopCounterMode(display=False) as counter:
            learner.update(next(batches))
        flops = counter.get_total_flops()
        before = matmul_peak(("fp32",))["fp32"]
        per_update = _time(lambda: learner.update(next(batches)), seconds)
        out[f"fp32_peak_around_{name}_gflops"] = (before + matmul_peak(("fp32",))["fp32"]) / 2
        out["device"] = str(learner.device)
        if learner.device.type == "cuda":
            out["gpu"] = torch.cuda.get_device_name(learner.device)
        out[f"{name}_updates_per_s"] = 1.0 / per_update
        out[f"{name}_gflops"] = flops / per_update / 1e9
        out["gflop_per_update"] = flops / 1e9
        out["sample_ms"] = 1e3 * _time(lambda: replay.sample(cfg.learning.batch_size, rng), 0.5)
        local = np.concatenate([b["obs"]["local"] for b in batches_list])
        out["local_active_share"] = sparse_local.active_share(torch.from_numpy(local).flatten(0, 1))
