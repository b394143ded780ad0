"""``sagmcs bench soak``: its growth figures checked on known inputs, and a short real run on a
local Ray cluster that samples every component."""

import json
import subprocess
import sys

import pytest
from scipy import stats

from services.bench.soak import memory_mib, slope_per_hour, summarize


def test_slope_is_the_least_squares_fit_in_mib_per_hour():
    points = [(0.0, 100.0), (1.0, 101.0), (2.0, 103.5), (3.0, 103.0), (5.0, 108.0)]
    t, y = zip(*points)
    assert slope_per_hour(points) == pytest.approx(stats.linregress(t, y).slope * 60)
    assert slope_per_hour(points[:1]) is None
    assert slope_per_hour([(1.0, 5.0), (1.0, 6.0)]) is None


def test_summary_keeps_a_restarted_component_by_name_and_skips_missing_samples():
    samples = [{"minutes": m, "rss_mib": {"learner": 400 + m, "shard-0": None if m == 1 else 300},
                "object_store_mib": None, "replay_steps": min(m, 2) * 100} for m in (0, 1, 2, 3)]
    samples.append({"minutes": 4, "rss_mib": {"learner": 410}, "object_store_mib": None,
                    "replay_steps": 200})
    rows = {r["name"]: r for r in summarize(samples[:4])}
    assert set(rows) == {"learner", "shard-0"}           # no object-store column without data
    assert rows["learner"]["growth_mib_per_h"] == pytest.approx(60.0)
    assert rows["learner"]["second_half_growth_mib_per_h"] == pytest.approx(60.0)
    assert rows["learner"]["first_mib"] == 400 and rows["learner"]["peak_mib"] == 403
    assert rows["shard-0"]["growth_mib_per_h"] == pytest.approx(0.0, abs=1e-6)
    # the replay is full from minute 2: growth after that, (403 − 402) and then (410 − 403)
    filled = {r["name"]: r for r in summarize(samples)}["learner"]["after_fill_growth_mib_per_h"]
    assert filled == pytest.approx(slope_per_hour([(2, 402), (3, 403), (4, 410)]))
    assert rows["learner"]["private_last_mib"] is None      # samples without the private part


def test_private_memory_tells_touched_shared_pages_from_growth_of_the_process_own():
    """RSS up 60 MiB/h after the fill in both; in one the private part stays flat (shared pages
    touched), in the other it grows as much (the process's own memory)."""
    samples = [{"minutes": m, "rss_mib": {"evaluator": 400 + m, "learner": 500 + m},
                "private_mib": {"evaluator": 300.0, "learner": 450 + m},
                "object_store_mib": None, "replay_steps": 100} for m in (0, 1, 2, 3)]
    rows = {r["name"]: r for r in summarize(samples)}
    assert rows["evaluator"]["after_fill_growth_mib_per_h"] == pytest.approx(60.0)
    assert rows["evaluator"]["private_after_fill_growth_mib_per_h"] == pytest.approx(0.0, abs=1e-6)
    assert rows["learner"]["private_after_fill_growth_mib_per_h"] == pytest.approx(60.0)
    assert rows["learner"]["private_last_mib"] == 453


def test_memory_of_this_process_and_of_a_gone_one():
    import os
    import psutil
    rss, private = memory_mib(os.getpid())
    assert 0 < private < rss == pytest.approx(psutil.Process().memory_info().rss / 2 ** 20, rel=0.2)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    assert memory_mib(dead.pid) == (None, None)


@pytest.mark.slow
def test_bench_soak_samples_every_component(tmp_path):
    png = tmp_path / "soak.png"
    proc = subprocess.run([sys.executable, "-m", "services.cli", "bench", "soak", "--preset",
                           "tiny", "--minutes", "0.4", "--interval", "4", "--set",
                           "env.episode_length=10", "--set", "replay.min_size=20", "--set",
                           "learning.batch_size=8", "--set", "eval.episodes=1", "--set",
                           "eval.interval_updates=40", "--plot", str(png), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout)
    assert len(report["samples"]) >= 3 and report["replay_budget_mib"] > 0
    names = {r["name"] for r in report["summary"]}
    assert {"driver", "learner", "evaluator", "shard-0", "shard-1", "rollout-0", "rollout-1",
            "object store"} <= names
    for r in report["summary"]:
        assert r["first_mib"] >= 0 and r["peak_mib"] >= max(r["first_mib"], r["last_mib"])
        if r["name"] != "object store":
            assert r["first_mib"] > 50       # a Python process with torch: not a stale pid
            assert 0 < r["private_last_mib"] < r["last_mib"]
    assert png.stat().st_size > 10_000


def test_bench_soak_bad_minutes_exit_2():
    proc = subprocess.run([sys.executable, "-m", "services.cli", "bench", "soak", "--minutes",
                           "nan"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--minutes" in proc.stderr


def test_table_has_a_row_per_component_and_dashes_for_missing_rates(capsys):
    from services.bench.soak import print_table
    summary = [{"name": "learner", "first_mib": 500.2, "last_mib": 530.0, "peak_mib": 540.0,
                "growth_mib_per_h": 12.34, "second_half_growth_mib_per_h": -1.0,
                "after_fill_growth_mib_per_h": None, "private_last_mib": 410.4,
                "private_after_fill_growth_mib_per_h": 0.04}]
    print_table({"preset": "small", "minutes": 30, "replay_budget_mib": 256.0,
                 "commit": "abc1234", "summary": summary})
    out = capsys.readouterr().out
    assert "30 min" in out and "256 MiB" in out
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in out.splitlines()
             if line.startswith("│")]
    assert cells == [["learner", "500", "530", "540", "+12.3", "-1.0", "–", "410", "+0.0"]]
