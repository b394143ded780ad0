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


def test_table_has_a_row_per_mode_with_speedup_and_learner_timing(capsys):
    from services.bench_system import print_table
    runs = [{"mode": "serial", "env_steps_per_s": 140.0, "updates_per_s": 14.0,
             "speedup_vs_serial": 1.0, "seconds": 60.0},
            {"mode": "ray, 2 actors", "env_steps_per_s": 120.0, "updates_per_s": 10.8,
             "speedup_vs_serial": 0.857, "seconds": 100.0, "learner_ms_per_update": 87.4,
             "learner_busy": 0.95}]
    print_table({"preset": "small", "samples_per_insert": 6.4, "commit": "abc1234", "runs": runs})
    out = capsys.readouterr().out
    assert "samples per insert 6.40" in out and "abc1234" in out
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in out.splitlines()
             if line.startswith("│")]
    assert cells == [["serial", "140", "14.0", "1.00", "–", "60"],
                     ["ray, 2 actors", "120", "10.8", "0.86", "87 (95%)", "100"]]
