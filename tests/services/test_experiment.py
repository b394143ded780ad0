"""`sagmcs experiment` as a user runs it: a tiny grid (Figure 6's two variants × 1 seed) on a real
local Ray cluster, interrupted with Ctrl-C while its trials train, resumed by re-running the same
command, its status, and its report."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from sagmcs.compare import compare
from sagmcs.train import checkpoint as ckpt

pytestmark = pytest.mark.slow

EPISODES = 100
SETS = [f"learning.episodes={EPISODES}", "env.episode_length=10", "replay.min_size=20",
        "learning.batch_size=8", "eval.episodes=2", "eval.interval_updates=40",
        "replay.samples_per_insert=1.6"]
TRIALS = ("dropout-0.5/seed0", "dropout-0/seed0")


def sagmcs(*args, **kw):
    return [sys.executable, "-m", "sagmcs", *args]


def run_cmd(out, *extra):
    sets = [x for s in SETS for x in ("--set", s)]
    return sagmcs("experiment", "run", "fig6", "--preset", "tiny", "--seeds", "1", *sets,
                  "--out", str(out), "--json", *extra)


def records(path, name):
    return [json.loads(x) for x in (path / name).read_text().splitlines()]


def test_grid_runs_is_interrupted_resumes_and_reports(tmp_path):
    out = tmp_path / "fig6"
    proc = subprocess.Popen(run_cmd(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 240
        first = out / TRIALS[0] / "checkpoints" / "latest.pt"
        while time.monotonic() < deadline and proc.poll() is None and not first.is_file():
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        os.kill(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-2000:]
    states = json.loads(stdout.strip().splitlines()[-1])["trials"]
    assert states[TRIALS[0]] == "interrupted", states
    interrupted = ckpt.load_checkpoint(first)[1]["counters"]
    assert 0 < interrupted["episodes"] < EPISODES

    status = subprocess.run(sagmcs("experiment", "status", str(out), "--json"),
                            capture_output=True, text=True, timeout=120)
    assert status.returncode == 0, status.stderr
    assert json.loads(status.stdout)["trials"][TRIALS[0]]["state"] == "interrupted"

    again = subprocess.run(run_cmd(out), capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert json.loads(again.stdout.strip().splitlines()[-1])["trials"] == {t: "done" for t in TRIALS}
    for trial in TRIALS:                       # resumed, not restarted: counters only grow
        rows = records(out / trial, "training.jsonl")
        episodes = [r["episode"] for r in rows]
        assert episodes == sorted(episodes) and len(set(episodes)) == len(episodes), episodes
        assert episodes[-1] == EPISODES
        evals = [r["updates"] for r in records(out / trial, "evaluations.jsonl")]
        assert evals == sorted(evals)
    # the same command once more has nothing left to do; another grid there is refused
    done = subprocess.run(run_cmd(out), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "ray" not in done.stderr.lower()
    other = subprocess.run(run_cmd(out, "--seeds", "2"), capture_output=True, text=True,
                           timeout=120)
    assert other.returncode == 2 and len(other.stderr.strip().splitlines()) == 1, other.stderr

    report = subprocess.run(sagmcs("experiment", "report", str(out), "--episodes", "4",
                                   "--seed", "7", "--json", "--marl-eval",
                                   str(tmp_path / "marl-eval.json")),
                            capture_output=True, text=True, timeout=600)
    assert report.returncode == 0, report.stderr[-2000:]
    data = json.loads((out / "report.json").read_text())
    layout = json.loads((tmp_path / "marl-eval.json").read_text())["sagmcs"][data["preset"]]
    assert sorted(layout) == ["trained at p = 0", "trained at p = 0.5"]
    for algorithm in layout.values():
        for run in algorithm.values():
            assert len(run["absolute_metrics"]["cfe"]) == 4 and "step_0" in run
    assert set(data["tables"][0]["across_seeds"]) == set(layout)
    assert [t["eval_dropout"] for t in data["tables"]] == [round(0.1 * i, 1) for i in range(11)]
    assert [r["policy"] for r in data["tables"][0]["rows"]] == [
        "trained at p = 0.5", "trained at p = 0", "greedy"]
    assert (out / "report.md").read_text().startswith("# Figure 6")
    assert (out / "report.png").stat().st_size > 0
    # the table is compare() of the cached held-out evaluations at that dropout
    cached = [dict(np.load(out / t / "heldout-best-4x7-p1.npz")) for t in TRIALS]
    rows = compare([("a", cached[0]), ("b", cached[1])])
    table = data["tables"][-1]["rows"]
    assert table[1]["metrics"]["cfe"]["mean"] == pytest.approx(rows[1]["metrics"]["cfe"]["mean"])
    assert table[1]["metrics"]["cfe"]["p_vs_first"] == pytest.approx(
        rows[1]["metrics"]["cfe"]["p_vs_first"], nan_ok=True)


def test_a_trial_stopped_before_it_wrote_anything_starts_over(tmp_path):
    """A cancel that lands while a trial sets up leaves its config.json and nothing else; the
    trial's status is then "new", and running it again trains it from the start."""
    from sagmcs.config import load_config
    from sagmcs.train.rundir import RunDir
    from services.run.experiment import run_trial
    cfg = load_config("tiny", [*SETS[1:], "learning.episodes=4"])
    path = tmp_path / "trial"
    RunDir(path).prepare(cfg, resume=False)            # as far as the cancelled set-up got
    out = run_trial._function(cfg, str(path), False, 1)
    assert out["counters"]["episodes"] == 4 and not out["interrupted"]
    assert RunDir(path).latest_checkpoint() is not None
