"""A real Prometheus server scrapes the exporter and answers a query through its HTTP API."""

import json
import math
import socket
import subprocess
import time
import urllib.parse
import urllib.request

import pytest

from services.api.metrics import MetricsExporter

pytestmark = pytest.mark.slow



@pytest.fixture
def prometheus(require_tool) -> str:
    """The prometheus executable; skip without it, fail under CI (tests/conftest.py)."""
    return require_tool("prometheus", ".ci/run installs Debian's prometheus package")


def start_prometheus(prometheus, config, data, tries=3):
    """(process, web port) of a Prometheus server that came up. Prometheus cannot bind port 0 and
    report it, so a free port is picked here; when another process took it meanwhile (Prometheus
    exits with "address already in use"), the next try picks another."""
    for _ in range(tries):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        proc = subprocess.Popen([prometheus, f"--config.file={config}",
                                 f"--storage.tsdb.path={data}",
                                 f"--web.listen-address=127.0.0.1:{port}"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/-/ready", timeout=5).read()
                return proc, port
            except OSError:
                time.sleep(0.5)             # not listening yet (or not ready: 503)
        err = proc.stderr.read().decode() if proc.poll() is not None else ""
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if "address already in use" not in err:
            raise AssertionError(f"Prometheus did not come up: {err[-2000:]}")
    raise AssertionError(f"Prometheus found no free port in {tries} tries")


def test_prometheus_scrapes_the_exporter(tmp_path, prometheus):
    exporter = MetricsExporter()
    metrics_port = exporter.start_http("127.0.0.1", 0)
    exporter.update_from_evaluation({"cfe": {"mean": 0.4242, "std": 0.1},
                                     "reward": {"mean": 12.5, "std": 1.0},
                                     "drained_share": {"mean": 0.125, "std": 0.0},
                                     "r_charge": {"mean": -0.75, "std": 0.25}})
    exporter.update_from_training({"updates": 37, "env_steps": 1200, "loss": 0.5})
    config = tmp_path / "prometheus.yml"
    config.write_text("global:\n  scrape_interval: 1s\nscrape_configs:\n  - job_name: sagmcs\n"
                      f"    static_configs:\n      - targets: ['127.0.0.1:{metrics_port}']\n")
    proc, web_port = start_prometheus(prometheus, config, tmp_path / "data")
    try:
        def query(expr):
            url = (f"http://127.0.0.1:{web_port}/api/v1/query?"
                   + urllib.parse.urlencode({"query": expr}))
            with urllib.request.urlopen(url, timeout=5) as response:
                return json.loads(response.read())["data"]["result"]

        result, deadline = [], time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                result = query('sagmcs_eval_cfe{job="sagmcs"}')
                if result:
                    break
            except OSError:
                pass  # not listening yet
            time.sleep(0.5)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert result, "Prometheus never scraped sagmcs_eval_cfe"
        assert float(result[0]["value"][1]) == pytest.approx(0.4242)
        updates = query("sagmcs_learner_updates_total")
        assert updates and float(updates[0]["value"][1]) == 37
        drained = query("sagmcs_eval_drained_share")
        assert drained and float(drained[0]["value"][1]) == 0.125
        terms = {r["metric"]["term"]: float(r["value"][1]) for r in query("sagmcs_eval_reward_term")}
        assert terms.keys() == {"r_self", "r_swarm", "r_charge", "r_energy", "shaping"}
        assert terms.pop("r_charge") == -0.75       # the others: not in the record, still NaN
        assert all(math.isnan(v) for v in terms.values())
        targets = json.loads(urllib.request.urlopen(
            f"http://127.0.0.1:{web_port}/api/v1/targets", timeout=5).read())
        assert targets["data"]["activeTargets"][0]["health"] == "up"
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        exporter.stop_http()
