"""The chaos test (issue 11): a `tiny` run with a learner group of two (issue 27) on a real local
Ray cluster while the test kills, at random moments and repeatedly, rollout actors, replay
shards, the evaluator, the learner (rank 0) and the group's other rank with SIGKILL (their pids
from the run's own gRPC status), then stops the driver with SIGTERM and resumes the run.
Nothing may be lost and nothing may go backwards."""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.request

import grpc
import pytest

from sagmcs.train import checkpoint as ckpt
from services.api.v1 import evaluator_pb2 as pb
from services.api.v1 import evaluator_pb2_grpc as pb_grpc

pytestmark = pytest.mark.slow

TOKEN = "chaos-token"
QUICK = ["env.episode_length=10", "replay.min_size=20", "learning.batch_size=8",
         "eval.episodes=2", "eval.interval_updates=40", "replay.samples_per_insert=1.6",
         "learning.checkpoint_interval_s=2"]
#: Every kind of component, three of them twice, in an order the seed shuffles.
VICTIMS = ["rollout-0", "rollout-1", "shard-0", "shard-1", "evaluator", "learner",
           "rollout-0", "learner", "learner-rank1", "learner-rank1"]
BOUND_S = 150          # per phase: a slow cluster start on a loaded 2-core machine fits


class Driver:
    """`sagmcs train` (distributed) in its own session, its stderr read line by line."""

    def __init__(self, run, *extra):
        args = [a for kv in QUICK for a in ("--set", kv)]
        env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "SAGMCS_TOKEN": TOKEN}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "train", "--preset", "tiny", *args,
             "--run-dir", str(run), "--num-actors", "2", "--num-shards", "2", "--num-learners", "2",
             "--grpc-port", "0", "--metrics-port", "0", "--json", *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
            start_new_session=True)
        self.err: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stderr:
            self.err.append(line)

    def port(self, pattern: str) -> int:
        deadline = time.monotonic() + BOUND_S
        while time.monotonic() < deadline and self.proc.poll() is None:
            for line in self.err:
                if m := re.search(pattern, line):
                    return int(m.group(1))
            time.sleep(0.2)
        raise AssertionError(f"no {pattern!r} on stderr: {''.join(self.err)[-2000:]}")

    def finish(self, timeout=BOUND_S):
        out = self.proc.stdout.read()
        self.proc.wait(timeout=timeout)
        self._reader.join(timeout=10)
        return out, "".join(self.err)

    def kill(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()


def rows(path, polling=True):
    """Every line of a record file, each parsed (a torn or glued line fails here). While
    ``polling``, a last line without its newline yet (an append still being written) is left
    for the next read; after the driver's exit every line counts."""
    if not path.is_file():
        return []
    text = path.read_text()
    if polling and not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
    return [json.loads(line) for line in text.splitlines()]


def wait_for(predicate, what, driver):
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline:
        assert driver.proc.poll() is None, f"driver exited while waiting for {what}: " \
                                           f"{''.join(driver.err)[-3000:]}"
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}: {''.join(driver.err)[-3000:]}")


def components(stub):
    reply = stub.GetStatus(pb.GetStatusRequest(), timeout=10,
                           metadata=(("authorization", f"Bearer {TOKEN}"),))
    return {c.name: c for c in reply.components}


def scrape(port, name):
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10).read().decode()
    m = re.search(rf"^{name} (\S+)$", text, re.M)
    return float(m.group(1)) if m else None


# Two dozen phases, each bounded by BOUND_S: the suite's 300 s a test cut it off on a slow VM
# (2026-12-25, where it had taken 260 s before), so it has a bound of its own.
@pytest.mark.timeout(900)
def test_chaos_kills_then_sigterm_then_resume(tmp_path):
    run = tmp_path / "run"
    training, evaluations = run / "training.jsonl", run / "evaluations.jsonl"
    rng = random.Random(11)
    victims = rng.sample(VICTIMS, len(VICTIMS))
    driver = Driver(run, "--episodes", "100000")
    try:
        grpc_port = driver.port(r"gRPC API on [\d.]+:(\d+)")
        metrics_port = driver.port(r"metrics on http://[\d.]+:(\d+)/")
        with grpc.insecure_channel(f"127.0.0.1:{grpc_port}") as channel:
            stub = pb_grpc.EvaluatorStub(channel)
            wait_for(lambda: any(r.get("updates", 0) > 0 for r in rows(training)),
                     "the first updates", driver)
            last_pid: dict[str, int] = {}
            for kills, name in enumerate(victims, start=1):
                time.sleep(rng.uniform(0.2, 2.5))           # a random moment
                seen = {}          # the status reply that the wait accepted: its pid is killed

                def running_anew():
                    c = seen["c"] = components(stub).get(name)
                    return c is not None and c.pid > 0 and c.pid != last_pid.get(name) \
                        and c.state == "running"
                wait_for(running_anew, f"{name} running with a new pid", driver)
                pid = last_pid[name] = seen["c"].pid
                assert pid > 0
                updates_before = rows(training)[-1]["updates"]
                os.kill(pid, signal.SIGKILL)
                wait_for(lambda: (r := rows(training)[-1])["restarts"]["total"] >= kills
                         and r["updates"] > updates_before,
                         f"progress and the restart counted after kill {kills} ({name})", driver)
            assert rows(training)[-1]["restarts"]["total"] == len(victims)
            wait_for(lambda: scrape(metrics_port, "sagmcs_actor_restarts_total") == len(victims),
                     "the restarts metric counting every kill", driver)
        os.kill(driver.proc.pid, signal.SIGTERM)
        out, err = driver.finish()
    finally:
        driver.kill()
    assert driver.proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["interrupted"] is True
    stopped = summary["counters"]
    assert ckpt.load_checkpoint(run / "checkpoints" / "latest.pt")[1]["counters"] == stopped

    resumed = Driver(run, "--resume", "--episodes", str(stopped["episodes"] + 8))
    try:
        out, err = resumed.finish()
    finally:
        resumed.kill()
    assert resumed.proc.returncode == 0, err[-3000:]
    final = json.loads(out.strip().splitlines()[-1])["counters"]
    assert final["episodes"] == stopped["episodes"] + 8
    assert final["updates"] > stopped["updates"]
    assert final["weights_version"] > stopped["weights_version"]

    train_rows, eval_rows = rows(training, polling=False), rows(evaluations, polling=False)
    for key in ("episode", "env_steps", "updates", "weights_version"):
        values = [r[key] for r in train_rows]
        assert values == sorted(values), (key, values)
    assert [r["updates"] for r in eval_rows] == sorted(r["updates"] for r in eval_rows)
    for name in ("latest.pt", "best.pt"):
        ckpt.load_checkpoint(run / "checkpoints" / name)
