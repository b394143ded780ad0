"""``sagmcs bench learner --learners``: a real learner group of 2 processes timed against one."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


def test_bench_learner_group_reports_each_size_and_the_all_reduce():
    proc = subprocess.run([sys.executable, "-m", "sagmcs", "bench", "learner", "--preset", "tiny",
                           "--learners", "1,2", "--seconds", "0.5", "--rounds", "3", "--set",
                           "learning.precision=fp32", "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout)
    one, two = report["runs"]
    assert (one["learners"], two["learners"]) == (1, 2) and one["speedup"] == 1.0
    assert report["rounds"] == 3
    for row in (one, two):                   # the median of the three rounds, each one beside it
        assert len(row["rounds_updates_per_s"]) == 3
        assert row["updates_per_s"] == sorted(row["rounds_updates_per_s"])[1]
    assert two["speedup"] == two["updates_per_s"] / one["updates_per_s"]
    assert one["rows_per_learner"] == 2 * two["rows_per_learner"] == report["batch_size"]
    assert two["updates"] > 0 and two["updates_per_s"] > 0 and two["allreduce_ms"] > 0
    assert two["allreduce_bytes"] == one["allreduce_bytes"] > 0 and "allreduce_ms" not in one
    assert two["targets_ahead"] > 0 and one["targets_ahead"] == 0   # the group's overlap ran
    # each rank's share of the run spent waiting in the all-reduce (for it and the other rank)
    assert len(two["rank_wait_share"]) == 2 and all(0 < w < 1 for w in two["rank_wait_share"])
    assert "rank_wait_share" not in one
    # round i moves the ranks i cores on: one learner is timed on every core it may use
    cores = sorted(os.sched_getaffinity(0))
    assert [c[0] for c in one["rounds_rank_cores"]] == [cores[i % len(cores)] for i in range(3)]
    assert all(len(set(c)) == min(2, len(cores)) for c in two["rounds_rank_cores"])


def test_the_table_has_each_ranks_wait():
    proc = subprocess.run([sys.executable, "-m", "sagmcs", "bench", "learner", "--preset", "tiny",
                           "--learners", "2", "--seconds", "0.3", "--set",
                           "learning.precision=fp32"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "waiting in it, per rank" in proc.stdout
    row = [line for line in proc.stdout.splitlines() if line.strip("│┃ ").startswith("2 ")]
    assert row and row[0].count("%") == 2, proc.stdout


def test_rounds_without_learners_is_one_line_and_exit_2():
    proc = subprocess.run([sys.executable, "-m", "sagmcs", "bench", "learner", "--preset", "tiny",
                           "--rounds", "3"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "--learners" in proc.stderr


def test_a_group_the_batch_does_not_split_over_is_one_line_and_exit_2():
    proc = subprocess.run([sys.executable, "-m", "sagmcs", "bench", "learner", "--preset", "tiny",
                           "--learners", "3", "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "split evenly" in proc.stderr
