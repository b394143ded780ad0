"""``sagmcs serve``: a real process serving a run directory over gRPC and Prometheus; queried with
the real ``sagmcs query`` client and scraped over HTTP."""

import json
import re
import subprocess
import sys
import time
import urllib.request

import pytest
from prometheus_client.parser import text_string_to_metric_families


@pytest.fixture
def served(trained_run):
    run_dir, _ = trained_run
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "serve", "--run-dir",
                             str(run_dir), "--grpc-port", "0", "--metrics-port", "0",
                             "--refresh", "0.2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = proc.stdout.readline()
        match = re.search(r"gRPC 127\.0\.0\.1:(\d+), metrics http://127\.0\.0\.1:(\d+)/metrics", line)
        assert match, (line, proc.poll(), proc.stderr.read() if proc.poll() is not None else "")
        yield int(match.group(1)), int(match.group(2))
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def query(*args):
    return subprocess.run([sys.executable, "-m", "services.cli", "query", *args],
                          capture_output=True, text=True, timeout=120)


def test_serve_answers_queries_and_scrapes(served, trained_run):
    grpc_port, metrics_port = served
    run_dir, _ = trained_run
    status = json.loads(query("status", "--target", f"127.0.0.1:{grpc_port}", "--json").stdout)
    assert status["counters"]["updates"] > 0
    latest = json.loads(query("latest", "--target", f"127.0.0.1:{grpc_port}", "--json").stdout)
    last = json.loads((run_dir / "evaluations.jsonl").read_text().splitlines()[-1])
    assert latest["cfe"]["mean"] == pytest.approx(last["cfe"]["mean"])
    deadline, samples = time.monotonic() + 20, {}
    while time.monotonic() < deadline:
        text = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=5).read()
        samples = {s.name: s.value for f in text_string_to_metric_families(text.decode())
                   for s in f.samples}
        if samples.get("sagmcs_learner_updates_total", 0) > 0:
            break
        time.sleep(0.2)
    assert samples["sagmcs_eval_cfe"] == pytest.approx(last["cfe"]["mean"])
    assert samples["sagmcs_learner_updates_total"] == status["counters"]["updates"]


def test_serve_refuses_a_directory_without_a_run(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "services.cli", "serve", "--run-dir",
                           str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "holds no run" in proc.stderr


@pytest.mark.parametrize("flag, value", [
    ("--refresh", "0"), ("--refresh", "-1"), ("--refresh", "nan"), ("--refresh", "inf"),
    ("--grpc-port", "-2"), ("--metrics-port", "70000"), ("--grpc-port", "http"),
])
def test_serve_refuses_bad_numbers_at_parse_time(tmp_path, flag, value):
    """--refresh 0 used to spin at full CPU; a bad port is refused before anything binds."""
    proc = subprocess.run([sys.executable, "-m", "services.cli", "serve", "--run-dir",
                           str(tmp_path), flag, value], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert f"argument {flag}" in proc.stderr and "Traceback" not in proc.stderr
