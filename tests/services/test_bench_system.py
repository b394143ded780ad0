"""``sagmcs bench system`` runs end to end on a real local Ray cluster (numbers not asserted)."""

import json
import subprocess
import sys

import numpy as np
import pytest


@pytest.mark.slow
def test_bench_system_smoke():
    proc = subprocess.run([sys.executable, "-m", "services.cli", "bench", "system", "--preset",
                           "tiny", "--seconds", "2", "--set", "env.episode_length=10",
                           "--set", "replay.min_size=20", "--set", "learning.batch_size=8",
                           "--actors", "2", "--repeats", "2", "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout)
    modes = [(r["repeat"], r["mode"]) for r in report["runs"]]
    assert modes == [(1, "serial"), (1, "ray, 2 actors"), (2, "serial"), (2, "ray, 2 actors")]
    assert all(r["env_steps"] > 0 and r["env_steps_per_s"] > 0 for r in report["runs"])
    assert "round 2/2: ray, 2 actors:" in proc.stderr        # progress, one line per run
    serial, ray = report["summary"]
    assert (serial["mode"], serial["runs"], ray["mode"], ray["runs"]) == \
        ("serial", 2, "ray, 2 actors", 2)
    for repeat in (1, 2):      # each Ray run against the serial run of its own round
        s, r = (x for x in report["runs"] if x["repeat"] == repeat)
        assert r["speedup_vs_serial"] == r["env_steps_per_s"] / s["env_steps_per_s"]
    assert report["samples_per_insert"] == 6.4          # tiny's replay.samples_per_insert
    for r in report["runs"]:    # sampled transitions per inserted env step in the window
        assert r["window_samples_per_insert"] == pytest.approx(
            r["updates_per_s"] * 8 / r["env_steps_per_s"])
    assert {"updates_min", "updates_max"} <= set(ray)
    if ray["updates_min"] > 0:           # a 2 s window may hold no update
        assert {"updates_geomean", "updates_ci95"} <= set(ray)
    for r in report["runs"]:
        if r["mode"] != "serial" and r["window_s"] > 0:      # the Ray learner's timing is reported (None: no update then)
            assert "learner_ms_per_update" in r and r["learner_busy"] >= 0
            assert r["targets_from_shards"] is None or 0 <= r["targets_from_shards"] <= 1
            assert r["targets_ahead"] is None or 0 <= r["targets_ahead"] <= 1
            if r["targets_ahead"] is not None and r["targets_from_shards"] is not None:
                assert r["targets_ahead"] + r["targets_from_shards"] <= 1 + 1e-9   # one source each
            # the learner thread's CPU time in its updates, a share of their wall time
            assert r["learner_cpu_share"] is None or 0 < r["learner_cpu_share"] <= 1.001
            assert r["learner_ms_per_update"] is None or r["learner_ms_per_update"] > 0


def test_bench_system_bad_actor_count_exit_2():
    proc = subprocess.run([sys.executable, "-m", "services.cli", "bench", "system", "--actors",
                           "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--actors" in proc.stderr


def test_bench_system_bad_repeats_exit_2():
    proc = subprocess.run([sys.executable, "-m", "services.cli", "bench", "system", "--repeats",
                           "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--repeats" in proc.stderr


def test_summary_takes_medians_and_the_range_of_the_ratios():
    from services.bench.system import summarize
    runs = [{"mode": "serial", "repeat": i, "env_steps_per_s": e, "updates_per_s": e / 10,
             "speedup_vs_serial": 1.0, "updates_vs_serial": 1.0}
            for i, e in ((1, 200.0), (2, 180.0), (3, 190.0))]
    runs += [{"mode": "ray, 2 actors", "repeat": i, "env_steps_per_s": e, "updates_per_s": u,
              "speedup_vs_serial": x, "updates_vs_serial": y}
             for i, e, u, x, y in ((1, 210.0, 20.0, 1.05, 1.0), (2, 171.0, 17.0, 0.95, 0.94),
                                   (3, 228.0, 21.0, 1.2, 1.1))]
    serial, ray = summarize(runs)
    assert serial == {"mode": "serial", "runs": 3, "env_steps_per_s": 190.0, "updates_per_s": 19.0,
                      "speedup_vs_serial": 1.0, "speedup_min": 1.0, "speedup_max": 1.0,
                      "speedup_geomean": 1.0, "speedup_ci95": [1.0, 1.0],
                      "updates_vs_serial": 1.0, "updates_min": 1.0, "updates_max": 1.0,
                      "updates_geomean": 1.0, "updates_ci95": [1.0, 1.0]}
    # geometric mean (1.05 · 0.95 · 1.2)^(1/3); t(0.975, 2) = 4.303 on the logs' standard error
    logs = np.log([1.05, 0.95, 1.2])
    half = 4.302653 * logs.std(ddof=1) / np.sqrt(3)
    assert ray["speedup_geomean"] == pytest.approx(np.exp(logs.mean()))
    assert ray["speedup_ci95"] == pytest.approx([np.exp(logs.mean() - half),
                                                 np.exp(logs.mean() + half)], rel=1e-6)
    assert (ray["env_steps_per_s"], ray["updates_per_s"], ray["speedup_vs_serial"],
            ray["speedup_min"], ray["speedup_max"], ray["updates_vs_serial"],
            ray["updates_min"], ray["updates_max"]) == (210.0, 20.0, 1.05, 0.95, 1.2, 1.0, 0.94, 1.1)
    assert ray["updates_geomean"] == pytest.approx(np.exp(np.log([1.0, 0.94, 1.1]).mean()))
    assert ray["updates_ci95"][0] < ray["updates_geomean"] < ray["updates_ci95"][1]


def test_no_interval_when_a_run_made_no_progress_in_its_window():
    from services.bench.system import ratio_interval
    assert ratio_interval([1.1, 0.0], "updates") == {}          # a geometric mean of 0 is none
    assert set(ratio_interval([1.1, 0.9], "updates")) == {"updates_geomean", "updates_ci95"}


def test_bench_system_bad_seconds_exit_2():
    proc = subprocess.run([sys.executable, "-m", "services.cli", "bench", "system", "--seconds",
                           "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--seconds" in proc.stderr


def test_table_has_a_row_per_mode_with_speedup_and_learner_timing(capsys):
    from services.bench.system import print_table
    runs = [{"mode": "serial", "env_steps_per_s": 140.0, "updates_per_s": 14.0,
             "speedup_vs_serial": 1.0, "updates_vs_serial": 1.0, "seconds": 60.0,
             "window_samples_per_insert": 6.4},
            {"mode": "ray, 2 actors", "env_steps_per_s": 120.0, "updates_per_s": 10.8,
             "speedup_vs_serial": 0.857, "updates_vs_serial": 0.771, "seconds": 100.0,
             "learner_ms_per_update": 87.4, "learner_busy": 0.95,
             "window_samples_per_insert": 5.76}]
    print_table({"preset": "small", "samples_per_insert": 6.4, "commit": "abc1234", "runs": runs})
    out = capsys.readouterr().out
    assert "samples per insert 6.40" in out and "abc1234" in out
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in out.splitlines()
             if line.startswith("│")]
    assert cells == [["serial", "140", "14.0", "1.00", "1.00", "6.40", "–", "60"],
                     ["ray, 2 actors", "120", "10.8", "0.86", "0.77", "5.76", "87 (95%)", "100"]]


def test_rounds_get_a_column_and_a_summary_table(capsys):
    from services.bench.system import print_table, summarize
    runs = [{"mode": "serial", "repeat": 1, "env_steps_per_s": 200.0, "updates_per_s": 20.0,
             "speedup_vs_serial": 1.0, "updates_vs_serial": 1.0, "seconds": 60.0},
            {"mode": "ray, 2 actors", "repeat": 1, "env_steps_per_s": 210.0, "updates_per_s": 19.0,
             "speedup_vs_serial": 1.05, "updates_vs_serial": 0.95, "seconds": 90.0,
             "learner_ms_per_update": 45.2, "learner_busy": 0.9},
            {"mode": "serial", "repeat": 2, "env_steps_per_s": 180.0, "updates_per_s": 18.0,
             "speedup_vs_serial": 1.0, "updates_vs_serial": 1.0, "seconds": 60.0},
            {"mode": "ray, 2 actors", "repeat": 2, "env_steps_per_s": 198.0, "updates_per_s": 18.8,
             "speedup_vs_serial": 1.09, "updates_vs_serial": 1.05, "seconds": 90.0,
             "learner_ms_per_update": 44.0, "learner_busy": 0.91}]
    print_table({"preset": "small", "samples_per_insert": 6.4, "commit": "abc1234", "repeats": 2,
                 "runs": runs, "summary": summarize(runs)})
    out = capsys.readouterr().out
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in out.splitlines()
             if line.startswith("│")]
    assert cells[:4] == [["1", "serial", "200", "20.0", "1.00", "1.00", "–", "–", "60"],
                         ["1", "ray, 2 actors", "210", "19.0", "1.05", "0.95", "–", "45 (90%)", "90"],
                         ["2", "serial", "180", "18.0", "1.00", "1.00", "–", "–", "60"],
                         ["2", "ray, 2 actors", "198", "18.8", "1.09", "1.05", "–", "44 (91%)", "90"]]
    assert "median of 2 rounds" in out
    assert cells[4:] == [["serial", "190", "19.0", "1.00 (1.00–1.00)", "–", "1.00 (1.00–1.00)", "–"],
                         ["ray, 2 actors", "204", "18.9", "1.07 (1.05–1.09)", "1.07 (0.84–1.36)",
                          "1.00 (0.95–1.05)", "1.00 (0.53–1.89)"]]


def test_learner_shares_are_of_the_learners_own_updates():
    """A checkpoint moves the run's update counter ahead of the learner's timings (a train call
    still in flight): the per-update time and the target shares divide by the learner's count."""
    from services.bench.system import _Rows
    rows = _Rows()

    def row(updates, learner_updates, busy, from_shards):
        return {"env_steps_per_s": 100.0, "updates_per_s": 1.0, "env_steps": 10 * updates,
                "updates": updates, "learner_update_s": busy, "learner_update_cpu_s": busy,
                "learner_updates": learner_updates, "learner_targets_from_shards": from_shards,
                "learner_targets_ahead": 0}
    for r in (row(0, 0, 0.0, 0), row(10, 10, 1.0, 10), row(22, 20, 2.0, 20)):
        rows(r)
        rows.rows[-1] = (float(len(rows.rows)), r)        # one second apart
    out = rows.rates(3.0)
    assert out["updates_per_s"] == 12.0                   # the run's own count, 10 → 22
    assert out["targets_from_shards"] == 1.0              # 10 of the learner's 10, not of 12
    assert out["learner_ms_per_update"] == pytest.approx(100.0)
