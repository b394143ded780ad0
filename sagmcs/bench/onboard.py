"""``sagmcs bench onboard``: the latency of one decision of the acting network, torch eager
against onnxruntime, one thread, as a UAV's own computer would run it.

What is timed: one forward call of the acting network (encoders, attention, GRU, Q head; the
action choice and the observation building are not included), on inputs prepared beforehand,
for one env (E = 1), in two sizes:

- ``1 UAV``: U = 1, one UAV's row of a real observation (its own window, the satellite map,
  its self features, a 1 × 1 adjacency, its hidden state): the smallest call that yields one
  decision, what a UAV deciding for itself alone computes;
- ``swarm``: U = the config's number of UAVs, the whole swarm's decisions in one call (what a
  ground station, or a UAV that runs its two-hop neighbourhood, computes).

Torch runs under ``no_grad`` on the checkpoint's model as ``evaluate`` builds it; onnxruntime on
the file ``sagmcs export --format onnx`` would write (exported in memory), one intra-op thread.
"""

from __future__ import annotations

import io
import time
from pathlib import Path
from typing import Any

import numpy as np

#: CPU flags the report names (bf16 and wide-vector support decide the kernels both runtimes use).
FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")


def cpu_flags() -> str:
    """The :data:`FLAGS` this CPU has, space-separated ("" where /proc/cpuinfo is unreadable)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                have = set(line.split(":", 1)[1].split())
                return " ".join(f for f in FLAGS if f in have)
    except OSError:
        pass
    return ""


def _percentiles(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean())}


def _timed(fn, repeats: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def bench_onboard(source: str | Path, repeats: int = 1000, warmup: int = 50) -> dict[str, Any]:
    """p50/p99 latency (ms) of one acting-network call, torch eager and onnxruntime, one
    thread, for checkpoint ``source``; the ONNX file's size and the torch weights' size (MB)."""
    import torch

    from sagmcs.deploy.onnx_export import acting_network, example_inputs, onnx_model, require
    from sagmcs.deploy.onnx_policy import OnnxNetwork, session_for
    from sagmcs.models import build_model
    from sagmcs.train.checkpoint import load_checkpoint, policy_state
    require("onnx", "onnxscript", "onnxruntime")
    import onnxruntime
    cfg, payload = load_checkpoint(source)
    model = build_model(cfg.model, cfg.env)
    model.load_state_dict(policy_state(payload))
    wrapper = acting_network(model, cfg)          # shielded as the checkpoint says
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        data = onnx_model(model, cfg, 0.0, {}).SerializeToString()
        weights = io.BytesIO()
        torch.save(model.state_dict(), weights)
        network = OnnxNetwork(session_for(data, threads=1), getattr(model, "hidden_size", 0))
        first, second = example_inputs(cfg, steps=2, num_envs=1)
        hidden = network.run(first)[1]          # the state after one step, as in flight
        calls = []
        for name, U in (("1 UAV", 1), ("swarm", cfg.env.num_uavs)):
            arrays = [a[:, :U, :U] if i == 4 else (a if i == 1 else a[:, :U])
                      for i, a in enumerate(second)]
            h = None if hidden is None else hidden[:, :U]
            tensors = [torch.from_numpy(a) for a in arrays] + (
                [] if h is None else [torch.from_numpy(h)])

            def torch_call():
                with torch.no_grad():
                    return wrapper(*tensors)

            def onnx_call():
                return network.run(arrays, h)

            out = torch_call()
            q = (out[0] if wrapper.recurrent else out).numpy()
            row = {"call": name, "num_envs": 1, "num_uavs": U,
                   "max_abs_diff": float(np.abs(onnx_call()[0] - q).max())}
            for runtime, fn in (("torch", torch_call), ("onnx", onnx_call)):
                row.update({f"{runtime}_{k}": v
                            for k, v in _percentiles(_timed(fn, repeats, warmup)).items()})
            row["speedup_p50"] = row["torch_p50_ms"] / row["onnx_p50_ms"]
            calls.append(row)
    finally:
        torch.set_num_threads(threads)
    return {"checkpoint": str(source), "preset": cfg.preset, "model": cfg.model.kind,
            "threads": 1, "repeats": repeats, "warmup": warmup, "torch": torch.__version__,
            "onnxruntime": onnxruntime.__version__, "cpu_flags": cpu_flags(),
            "onnx_mb": len(data) / 1e6, "torch_weights_mb": weights.getbuffer().nbytes / 1e6,
            "calls": calls}
