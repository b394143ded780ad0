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
        # to 60 GFLOP/s fp32, by the fp32 peak measured around this precision's timed updates
        assert report[f"{name}_updates_per_s_normalised"] == pytest.approx(
            report[f"{name}_updates_per_s"] * 60.0 / report[f"fp32_peak_around_{name}_gflops"])
    assert report["fp32_matmul_peak_gflops"] == pytest.approx(
        (report["fp32_peak_around_fp32_gflops"] + report["fp32_peak_around_bf16_gflops"]) / 2)
    assert report["gflop_per_update"] > 0.01 and report["sample_ms"] > 0


def test_a_rate_is_normalised_by_the_peaks_measured_just_before_and_after_its_updates(
        monkeypatch):
    """A VM that runs at 50 GFLOP/s before the timed updates and 70 after normalises them by 60:
    the updates/s as measured (at the reference peak) — not by a peak from another moment."""
    import itertools

    import sagmcs.bench as bench
    peaks = itertools.cycle([50.0, 70.0])          # before, after (for bf16 too where native)
    monkeypatch.setattr(bench, "matmul_peak",
                        lambda precisions=("fp32",): {p: next(peaks) for p in precisions})
    report = bench_learner(load_config("tiny", ["learning.batch_size=32"]), seconds=0.05)
    assert report["fp32_peak_around_fp32_gflops"] == report["fp32_matmul_peak_gflops"] == 60.0
    assert report["fp32_updates_per_s_normalised"] == pytest.approx(report["fp32_updates_per_s"])


@pytest.mark.parametrize("seconds_per_probe_call, sizes_timed", [(1e-4, [256, 2048]), (0.01, [256])])
def test_the_matmul_peak_stops_at_the_probe_for_a_precision_too_slow_to_be_a_peak(
        monkeypatch, seconds_per_probe_call, sizes_timed):
    """A 256² call of 0.01 s predicts 5 s per 2048² call (as an emulated bf16's would): the probe's
    figure is reported and the large matmul is never run; a fast probe goes on to the 2048² peak.
    (fp32 stands in: the faked timings decide, and a real 2048² bf16 call takes a minute on AVX2.)"""
    import sagmcs.bench as bench
    timed = []

    def fake_time(fn, min_seconds=1.0, min_calls=3):
        n = fn().shape[0]
        timed.append(n)
        return seconds_per_probe_call * (n / 256) ** 3
    monkeypatch.setattr(bench, "_time", fake_time)
    peak = bench.matmul_peak(("fp32",))
    assert timed == sizes_timed
    assert peak["fp32"] == pytest.approx(2 * 256 ** 3 / seconds_per_probe_call / 1e9)


def test_machine_info_names_the_commit_and_whether_the_tree_differs_from_it():
    import subprocess
    from pathlib import Path

    from sagmcs.bench import machine_info
    root = Path(__file__).resolve().parents[2]
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    if not head:
        pytest.skip("not a git checkout")
    changed = subprocess.run(["git", "-C", str(root), "diff", "--quiet", "HEAD", "--"]).returncode
    assert machine_info()["commit"] == head + ("+changes" if changed else "")


def test_learner_benchmark_times_the_sparse_local_cnn_or_the_dense_layers(monkeypatch):
    """The default is the model's own sparse path; "dense" times the plain layers, which count
    more FLOPs for the same update; either way the switch is left as it was."""
    from sagmcs.models import sparse_local
    cfg = load_config("tiny", ["learning.batch_size=32"])
    sparse = bench_learner(cfg, seconds=0.05)
    dense = bench_learner(cfg, seconds=0.05, local_cnn="dense")
    assert sparse_local.ENABLED is True
    assert sparse["local_cnn"] == "sparse" and dense["local_cnn"] == "dense"
    assert 0 < sparse["local_active_share"] == dense["local_active_share"] < sparse_local.MAX_ACTIVE_SHARE
    assert sparse["gflop_per_update"] < dense["gflop_per_update"]


def test_learner_benchmark_says_when_the_sparse_path_does_not_apply():
    """A strided first local conv takes the dense layers: the report says so."""
    cfg = load_config("tiny", ["learning.batch_size=32", "model.local_first_stride=2"])
    report = bench_learner(cfg, seconds=0.05)
    assert report["local_cnn"].startswith("dense (the sparse path does not apply")


def test_learner_benchmark_times_batches_a_trained_policy_flew():
    """--batches-from: the episodes come from the shipped small policy, whose windows hold
    another share of active positions than a random policy's."""
    cfg = load_config("small", ["learning.batch_size=16", "learning.precision=fp32"])
    random_report = bench_learner(cfg, seconds=0.05)
    trained = bench_learner(cfg, seconds=0.05, policy_from="pretrained/small-ms-sdrgn.pt")
    assert random_report["batches_from"] == "random policy"
    assert trained["batches_from"] == "pretrained/small-ms-sdrgn.pt"
    assert trained["fp32_updates_per_s"] > 0
    assert trained["local_active_share"] != random_report["local_active_share"]


def test_learner_benchmark_refuses_a_checkpoint_for_other_shapes():
    from sagmcs.files import CheckpointError
    with pytest.raises(CheckpointError, match="checkpoint"):
        bench_learner(load_config("tiny", ["learning.batch_size=32"]), seconds=0.05,
                      policy_from="pretrained/small-ms-sdrgn.pt")
