"""``sagmcs.bench``'s learner benchmark on the tiny preset: what it reports, not how fast."""

import pytest

from sagmcs.bench import bench_learner
from sagmcs.config import load_config


def test_learner_benchmark_reports_both_precisions_with_the_flops_of_an_update():
    report = bench_learner(load_config("tiny", ["learning.batch_size=32"]), seconds=0.05)
    assert report["batch_size"] == 32 and report["threads"] >= 1
    assert report["precision"] == "fp32 → fp32" and report["device"] == "cpu"    # tiny is fp32
    for name in ("fp32", "bf16"):
        assert report[f"{name}_updates_per_s"] > 0
        assert report[f"{name}_gflops"] == pytest.approx(
            report["gflop_per_update"] * report[f"{name}_updates_per_s"])
    assert report["gflop_per_update"] > 0.01 and report["sample_ms"] > 0
