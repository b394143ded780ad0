"""``sagmcs bench system`` runs end to end on a real local Ray cluster (numbers not asserted)."""

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_bench_system_smoke():
    proc = subprocess.run([sys.executable, "-m", "services.cli", "bench", "system", "--preset",
                           "tiny", "--seconds", "4", "--set", "env.episode_length=10",
                           "--set", "replay.min_size=20", "--set", "learning.batch_size=8",
                           "--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout)
    modes = [r["mode"] for r in report["runs"]]
    assert modes == ["serial", "ray, 1 actor", "ray, 2 actors"]
    assert all(r["env_steps"] > 0 and r["env_steps_per_s"] > 0 for r in report["runs"])
    assert report["samples_per_insert"] == 6.4          # tiny's replay.samples_per_insert
    for r in report["runs"][1:]:
        if r["window_s"] > 0:      # the Ray learner's timing is reported (None: no update then)
            assert "learner_ms_per_update" in r and r["learner_busy"] >= 0
            assert r["learner_ms_per_update"] is None or r["learner_ms_per_update"] > 0


def test_bench_system_bad_actor_count_exit_2():
    proc = subprocess.run([sys.executable, "-m", "services.cli", "bench", "system", "--actors",
                           "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--actors" in proc.stderr


def test_bench_system_bad_seconds_exit_2():
    proc = subprocess.run([sys.executable, "-m", "services.cli", "bench", "system", "--seconds",
                           "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--seconds" in proc.stderr
