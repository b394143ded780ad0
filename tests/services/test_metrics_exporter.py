"""The Prometheus exporter: a real HTTP scrape on 127.0.0.1, parsed by prometheus_client's parser
(and checked by ``promtool check metrics`` where promtool is installed)."""

from __future__ import annotations

import math
import socket
import subprocess
import urllib.request
from pathlib import Path

import pytest
from prometheus_client import REGISTRY
from prometheus_client.parser import text_string_to_metric_families

from sagmcs.env.metrics import DIAGNOSTIC_NAMES
from sagmcs.train.rundir import read_jsonl
from services.api.metrics import METRIC_FAMILIES, POLICY_LAG_BUCKETS, REWARD_TERMS, MetricsExporter

REQUIRED = {  # DESIGN §4.4 and the learner's time, name as exposed → type
    "sagmcs_eval_cfe": "gauge", "sagmcs_eval_coverage": "gauge", "sagmcs_eval_fairness": "gauge",
    "sagmcs_eval_energy": "gauge", "sagmcs_eval_episode_reward": "gauge",
    "sagmcs_env_steps_total": "counter", "sagmcs_episodes_total": "counter",
    "sagmcs_learner_updates_total": "counter", "sagmcs_learner_loss": "gauge",
    "sagmcs_learner_alpha": "gauge", "sagmcs_policy_entropy": "gauge",
    "sagmcs_replay_size": "gauge", "sagmcs_weights_version": "gauge",
    "sagmcs_policy_lag": "histogram", "sagmcs_actor_restarts_total": "counter",
    "sagmcs_learner_update_seconds_total": "counter", "sagmcs_learner_wait_seconds_total": "counter",
    "sagmcs_learner_group_wait_seconds_total": "counter",
    # behaviour diagnostics of the latest evaluation
    "sagmcs_eval_drained_share": "gauge", "sagmcs_eval_station_visits": "gauge",
    "sagmcs_eval_collisions": "gauge", "sagmcs_eval_reward_term": "gauge",
}
#: diagnostic key of an evaluation record → (metric name, labels) it sets.
DIAGNOSTIC_SERIES = {"drained_share": ("sagmcs_eval_drained_share", {}),
                     "station_visits": ("sagmcs_eval_station_visits", {}),
                     "collisions": ("sagmcs_eval_collisions", {}),
                     **{t: ("sagmcs_eval_reward_term", {"term": t}) for t in REWARD_TERMS}}


def scrape(port: int) -> str:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10) as resp:
        assert resp.status == 200
        return resp.read().decode()


def families(text: str) -> dict:
    """name as exposed (counters with _total) → parsed family; prometheus_client's companion
    ``*_created`` timestamps of counters and histograms are left out."""
    out = {}
    for fam in text_string_to_metric_families(text):
        if fam.name.endswith("_created") and fam.type == "gauge":
            continue
        out[fam.name + "_total" if fam.type == "counter" else fam.name] = fam
    return out


def samples(fam) -> dict:
    return {(s.name, tuple(sorted(s.labels.items()))): s.value for s in fam.samples}


def listening_addresses(port: int) -> set[str]:
    """The local addresses of the TCP sockets listening on ``port``, as the kernel reports them
    (/proc/net/tcp and tcp6): {"127.0.0.1"} for a loopback-only server, {"0.0.0.0"} for all."""
    found = set()
    for name, family in (("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6)):
        table = Path("/proc/net") / name
        if not table.exists():
            continue
        for line in table.read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, _, hex_port = local.partition(":")
            if state != "0A" or int(hex_port, 16) != port:      # 0A: LISTEN
                continue
            raw = bytes.fromhex(address)       # 32-bit words in host (little-endian) order
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            found.add(socket.inet_ntop(family, raw))
    return found


@pytest.fixture
def exporter():
    exp = MetricsExporter()
    yield exp
    exp.stop_http()


def test_scrape_has_every_metric_with_its_type(exporter, trained_run):
    path, result = trained_run
    for row in read_jsonl(path / "training.jsonl"):
        exporter.update_from_training(row)
    exporter.update_from_training({"weights_version": result.counters.weights_version,
                                   "replay_size": {"0": 40, "1": 38}, "policy_lag": [0, 1, 3, 3, 900],
                                   "actor_restarts": 2})
    latest = read_jsonl(path / "evaluations.jsonl")[-1]
    exporter.update_from_evaluation(latest)
    port = exporter.start_http()
    fams = families(scrape(port))
    assert {name: fam.type for name, fam in fams.items()} == REQUIRED == METRIC_FAMILIES
    assert all(fam.documentation for fam in fams.values())

    def value(name, **labels):
        key = (name, tuple(sorted(labels.items())))
        return samples(fams[name if name in fams else name.rsplit("_", 1)[0]])[key]

    assert value("sagmcs_eval_cfe") == latest["cfe"]["mean"]
    assert value("sagmcs_eval_episode_reward") == latest["reward"]["mean"]
    assert value("sagmcs_eval_energy") == latest["energy"]["mean"]
    assert set(DIAGNOSTIC_NAMES) <= latest.keys()          # the trainer records them
    for key, (name, labels) in DIAGNOSTIC_SERIES.items():
        assert value(name, **labels) == latest[key]["mean"], key
    assert value("sagmcs_env_steps_total") == result.counters.env_steps
    assert value("sagmcs_episodes_total") == result.counters.episodes
    assert value("sagmcs_learner_updates_total") == result.counters.updates
    assert value("sagmcs_actor_restarts_total") == 2
    assert value("sagmcs_weights_version") == result.counters.weights_version
    last = read_jsonl(path / "training.jsonl")[-1]
    assert value("sagmcs_learner_loss") == last["loss"]
    assert value("sagmcs_learner_alpha") == last["alpha"]
    assert value("sagmcs_policy_entropy") == last["entropy"]
    assert value("sagmcs_replay_size", shard="0") == 40
    assert value("sagmcs_replay_size", shard="1") == 38
    lag = samples(fams["sagmcs_policy_lag"])
    assert lag[("sagmcs_policy_lag_count", ())] == 5 and lag[("sagmcs_policy_lag_sum", ())] == 907
    assert lag[("sagmcs_policy_lag_bucket", (("le", "1.0"),))] == 2
    assert lag[("sagmcs_policy_lag_bucket", (("le", "4.0"),))] == 4
    assert lag[("sagmcs_policy_lag_bucket", (("le", "+Inf"),))] == 5
    assert len([k for k in lag if k[0] == "sagmcs_policy_lag_bucket"]) == len(POLICY_LAG_BUCKETS) + 1


def test_diagnostic_gauges(exporter):
    assert set(DIAGNOSTIC_SERIES) == set(DIAGNOSTIC_NAMES)
    port = exporter.start_http()
    fams = families(scrape(port))     # before any evaluation: every series is there, NaN
    for key, (name, labels) in DIAGNOSTIC_SERIES.items():
        assert math.isnan(samples(fams[name])[(name, tuple(labels.items()))]), key
    assert "reward term" in fams["sagmcs_eval_reward_term"].documentation
    given = {"drained_share": 0.125, "station_visits": 1.5, "collisions": 0.25, "r_self": 0.0625,
             "r_swarm": 0.1875, "r_charge": -0.75, "r_energy": -0.046875, "shaping": 0.015625}
    exporter.update_from_evaluation({"cfe": {"mean": 0.5, "std": 0.1},
                                     **{k: {"mean": v, "std": 0.01} for k, v in given.items()}})
    fams = families(scrape(port))
    for key, (name, labels) in DIAGNOSTIC_SERIES.items():
        assert samples(fams[name])[(name, tuple(labels.items()))] == given[key], key
    assert samples(fams["sagmcs_eval_reward_term"]).keys() == {
        ("sagmcs_eval_reward_term", (("term", t),)) for t in REWARD_TERMS}
    # an older record without diagnostics updates the metrics and leaves the diagnostics be
    exporter.update_from_evaluation({"cfe": {"mean": 0.75, "std": 0.1}})
    exporter.update_from_evaluation({"collisions": 2.0, "metrics": {"r_self": {"mean": 0.5}}})
    fams = families(scrape(port))
    assert samples(fams["sagmcs_eval_cfe"])[("sagmcs_eval_cfe", ())] == 0.75
    assert samples(fams["sagmcs_eval_collisions"])[("sagmcs_eval_collisions", ())] == 2.0
    assert samples(fams["sagmcs_eval_drained_share"])[("sagmcs_eval_drained_share", ())] == 0.125
    terms = samples(fams["sagmcs_eval_reward_term"])
    assert terms[("sagmcs_eval_reward_term", (("term", "r_self"),))] == 0.5
    assert terms[("sagmcs_eval_reward_term", (("term", "r_charge"),))] == -0.75


def test_counters_follow_totals(exporter):
    port = exporter.start_http()
    exporter.update_from_training({"env_steps": 100, "episode": 10, "updates": 5})
    exporter.update_from_training({"env_steps": 100, "episode": 10, "updates": 5})   # no change
    exporter.update_from_training({"env_steps": 50})                                 # backwards
    exporter.update_from_training({"env_steps": 160, "updates": float("nan"), "loss": "x"})
    exporter.update_from_training({"learner_update_s": 2.5, "learner_wait_s": 0.25})
    exporter.update_from_training({"learner_update_s": 4.0, "learner_wait_s": 0.25,
                                   "learner_group_wait_s": 0.5})
    fams = families(scrape(port))
    assert samples(fams["sagmcs_learner_update_seconds_total"])[
        ("sagmcs_learner_update_seconds_total", ())] == 4.0
    assert samples(fams["sagmcs_learner_wait_seconds_total"])[
        ("sagmcs_learner_wait_seconds_total", ())] == 0.25
    assert samples(fams["sagmcs_learner_group_wait_seconds_total"])[
        ("sagmcs_learner_group_wait_seconds_total", ())] == 0.5
    assert samples(fams["sagmcs_env_steps_total"])[("sagmcs_env_steps_total", ())] == 160
    assert samples(fams["sagmcs_episodes_total"])[("sagmcs_episodes_total", ())] == 10
    assert samples(fams["sagmcs_learner_updates_total"])[("sagmcs_learner_updates_total", ())] == 5


def test_own_registry_and_loopback(exporter):
    other = MetricsExporter()           # a second exporter in the same process does not clash
    other.update_from_evaluation({"cfe": 0.5})
    assert b"sagmcs_eval_cfe 0.5" in other.render()
    assert not [m for m in REGISTRY.collect() if m.name.startswith("sagmcs_")]
    port = exporter.start_http()
    assert "sagmcs_eval_cfe NaN" in scrape(port)          # no evaluation yet: not a 0
    assert listening_addresses(port) == {"127.0.0.1"}    # loopback only, by default
    with pytest.raises(RuntimeError, match="already running"):
        exporter.start_http()
    exporter.stop_http()
    with pytest.raises(OSError):
        scrape(port)


def test_promtool_check_metrics(exporter, require_tool):
    promtool = require_tool("promtool", "apt-get install prometheus provides it")
    exporter.update_from_training({"env_steps": 10, "episodes": 1, "updates": 2, "loss": 0.1,
                                   "alpha": 0.2, "entropy": 1.5, "weights_version": 2,
                                   "replay_size": {"0": 5, "1": 6}, "policy_lag": [0, 2],
                                   "actor_restarts": 1, "learner_update_s": 1.5,
                                   "learner_wait_s": 0.1})
    exporter.update_from_evaluation({m: {"mean": 0.5, "std": 0.1}
                                     for m in ("reward", "cfe", "coverage", "fairness", "energy",
                                               *DIAGNOSTIC_NAMES)})
    text = scrape(exporter.start_http())
    proc = subprocess.run([promtool, "check", "metrics"], input=text, capture_output=True,
                          text=True, timeout=30)
    assert proc.returncode == 0 and not proc.stdout.strip() and not proc.stderr.strip(), \
        proc.stdout + proc.stderr


def test_every_family_and_every_shard_series_is_there_from_the_first_scrape():
    """Before any stats, update or evaluation (a service that just started, under load): every
    promised family with its label set, NaN where nothing is known yet, 0 for the counters."""
    exporter = MetricsExporter(shards=3)
    port = exporter.start_http()
    try:
        fams = families(scrape(port))
    finally:
        exporter.stop_http()
    assert {name: fam.type for name, fam in fams.items()} == METRIC_FAMILIES
    sizes = samples(fams["sagmcs_replay_size"])
    assert sorted(sizes) == [("sagmcs_replay_size", (("shard", str(i)),)) for i in range(3)]
    assert all(math.isnan(v) for v in sizes.values())
    for name in ("sagmcs_eval_cfe", "sagmcs_learner_loss", "sagmcs_learner_alpha"):
        assert math.isnan(samples(fams[name])[(name, ())]), name
    assert samples(fams["sagmcs_learner_updates_total"])[("sagmcs_learner_updates_total", ())] == 0
    exporter.set_replay_sizes({"1": 40})
    assert b'sagmcs_replay_size{shard="1"} 40.0' in exporter.render()
