"""``sagmcs.bench``'s learner benchmark on the tiny preset: what it reports, not how fast."""

import pytest

from sagmcs.bench import bench_inference, bench_learner
from sagmcs.config import load_config
from sagmcs.learning.learner import native_bf16


def _no_bf16_hardware(monkeypatch):
    """The capability probe of an AVX2-only CPU (no AMX, no AVX512-BF16)."""
    import torch
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)


def test_learner_and_inference_benchmarks_report_bf16_as_unsupported_without_it(monkeypatch):
    _no_bf16_hardware(monkeypatch)
    cfg = load_config("tiny", ["learning.batch_size=32", "learning.precision=auto"])
    learner = bench_learner(cfg, seconds=0.05)
    inference = bench_inference(cfg, num_envs=2)
    for report in (learner, inference):
        assert report["bf16_supported"] is False
        assert "no bf16 arithmetic" in report["bf16_unsupported"]
        assert not [k for k in report if k.startswith("bf16_") and k.endswith("_per_s")]
    assert learner["precision"] == "auto → fp32" and learner["fp32_updates_per_s"] > 0
    # nor the matmul peak of an emulated bf16 (4 minutes of the suite on an AVX2 CPU)
    assert learner["fp32_matmul_peak_gflops"] > 0 and "bf16_matmul_peak_gflops" not in learner
    assert inference["fp32_agent_forwards_per_s"] > 0


def test_learner_benchmark_reports_both_precisions_with_the_flops_of_an_update(monkeypatch):
    import torch
    if not native_bf16(torch.device("cpu")):        # emulated here: the plain conv's bf16 path
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True)
    report = bench_learner(load_config("tiny", ["learning.batch_size=32"]), seconds=0.05)
    assert report["batch_size"] == 32 and report["threads"] >= 1
    assert report["precision"] == "fp32 → fp32" and report["device"] == "cpu"    # tiny is fp32
    assert report["bf16_supported"] is True and "bf16_unsupported" not in report
    for name in ("fp32", "bf16"):
        assert report[f"{name}_updates_per_s"] > 0
        assert report[f"{name}_gflops"] == pytest.approx(
            report["gflop_per_update"] * report[f"{name}_updates_per_s"])
    assert report["gflop_per_update"] > 0.01 and report["sample_ms"] > 0
