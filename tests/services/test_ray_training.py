"""Distributed training on a real local Ray cluster (2 CPUs, no mocks): progress, a rollout actor
killed by process id mid-run, resume. One cluster for the module (ray.init costs ~5 s)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.request

import grpc
import numpy as np
import pytest
import torch

import ray  # noqa: E402

from sagmcs.config import load_config  # noqa: E402
from sagmcs.env.metrics import summarize  # noqa: E402
from sagmcs.train import checkpoint as ckpt  # noqa: E402
from sagmcs.config import with_episodes  # noqa: E402
from sagmcs.train.builder import evaluate_network  # noqa: E402
from sagmcs.train.serial import train_serial  # noqa: E402
from services.api.v1 import evaluator_pb2 as pb  # noqa: E402
from services.api.v1 import evaluator_pb2_grpc as pb_grpc  # noqa: E402
from services.run.launch import Endpoints, start_ray, train_distributed  # noqa: E402
from sagmcs.replay import concat_batches  # noqa: E402
from sagmcs.rollout import play_episodes  # noqa: E402
from services.actors.learner import split  # noqa: E402
from services.actors.replay_shard import ReplayShard  # noqa: E402

pytestmark = pytest.mark.slow

QUICK = ["env.episode_length=10", "replay.min_size=20", "learning.batch_size=8",
         "eval.episodes=2", "eval.interval_updates=40", "replay.samples_per_insert=1.6",
         "services.num_actors=2", "services.num_shards=2"]


def quick_cfg(*extra, episodes=None):
    return with_episodes(load_config("tiny", QUICK + list(extra)), episodes)


def test_cli_routes_train_to_the_launcher():
    proc = subprocess.run([sys.executable, "-m", "services.cli", "train", "--help"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    for flag in ("--num-actors", "--num-shards", "--duration", "--address", "--resume"):
        assert flag in proc.stdout


def test_ctrl_c_writes_a_final_checkpoint(tmp_path):
    """SIGINT to the whole process group, as a terminal's Ctrl-C (the driver alone handles it: the
    local cluster's daemons ignore it): the driver writes the final checkpoint, shuts Ray down
    and exits with 128 + the signal. SIGTERM to the driver alone, as Kubernetes, ``ray job stop``
    and systemd send, ends the chaos test (test_chaos.py) with the same checks. The run is a
    process of its own, with its own local cluster."""
    signum = signal.SIGINT
    run = tmp_path / "run"
    args = [a for kv in QUICK for a in ("--set", kv)]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "train", "--preset", "tiny",
                             *args, "--episodes", "100000", "--run-dir", str(run), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True,
                            # a suite started in the background inherits SIGINT ignored; a
                            # terminal's Ctrl-C reaches a driver that has its default handler
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        # bounds generous enough for a slow local-cluster start on a loaded 2-core machine
        deadline = time.monotonic() + 240
        training = run / "training.jsonl"
        while time.monotonic() < deadline and proc.poll() is None:
            if training.is_file() and training.read_text().count("\n") >= 4:
                break
            time.sleep(0.5)
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert training.is_file() and training.read_text().count("\n") >= 4, "no training rows"
        os.killpg(proc.pid, signum)
        out, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 128 + signum, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["interrupted"] is True and summary["counters"]["episodes"] >= 8
    _, payload = ckpt.load_checkpoint(run / "checkpoints" / "latest.pt")
    assert payload["counters"] == summary["counters"]


@pytest.fixture(scope="module")
def cluster():
    start_ray(num_cpus=2)         # the service's own start: loopback, capped store, retried
    try:
        yield
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def first_run(cluster, tmp_path_factory):
    path = tmp_path_factory.mktemp("ray") / "run"
    rows, scraped, statuses, refusals = [], [], [], []
    cores = {}

    def on_progress(row):
        rows.append(row)
        # scrape once every shard has reported its size (shard stats arrive one by one)
        if not scraped and row.get("updates", 0) > 0 and len(row.get("replay_size") or {}) == 2 \
                and row.get("metrics_port"):
            url = f"http://127.0.0.1:{row['metrics_port']}/metrics"
            scraped.append(urllib.request.urlopen(url, timeout=10).read().decode())
        if not statuses and row.get("updates", 0) > 0 and row.get("grpc_port"):
            with grpc.insecure_channel(f"127.0.0.1:{row['grpc_port']}") as channel:
                stub = pb_grpc.EvaluatorStub(channel)
                statuses.append(stub.GetStatus(pb.GetStatusRequest(), timeout=10,
                                               metadata=(("authorization", f"Bearer {TOKEN}"),)))
                for c in statuses[0].components:       # while the processes run
                    cores[c.name] = sorted(os.sched_getaffinity(c.pid))
                try:
                    stub.GetStatus(pb.GetStatusRequest(), timeout=10)
                except grpc.RpcError as exc:
                    refusals.append(exc.code())
                else:
                    refusals.append(None)

    result = train_distributed(quick_cfg("eval.keep_policies=true", episodes=24), path,
                               on_progress=on_progress,
                               endpoints=Endpoints(metrics_port=0, grpc_port=0, token=TOKEN))
    CORES[path] = cores
    return path, result, rows, scraped, statuses, refusals


CORES = {}          # run path -> {component: the cores its process ran on mid-run}

TOKEN = "a-bearer-token-for-the-run"


def test_the_runs_grpc_api_requires_its_token(first_run):
    *_, statuses, refusals = first_run
    assert statuses and refusals == [grpc.StatusCode.UNAUTHENTICATED]


def test_training_makes_progress(first_run):
    path, result, rows, *_ = first_run
    c = result.counters
    assert c.episodes == 24 and c.env_steps == 240
    assert c.updates > 0 and c.weights_version == c.updates
    versions = [r["weights_version"] for r in rows if "weights_version" in r]
    assert versions[-1] > versions[0]
    # the replay shards computed target values the learner trained on (services.shard_targets)
    given = [r["learner_targets_from_shards"] for r in rows if "learner_targets_from_shards" in r]
    assert 0 < given[-1] <= c.updates
    assert len(rows) >= 2 and rows[-1]["env_steps"] > rows[0]["env_steps"]
    evals = [json.loads(x) for x in (path / "evaluations.jsonl").read_text().splitlines()]
    assert evals and len(evals) == c.evaluations
    assert evals[-1]["updates"] == c.updates and set(evals[-1]["cfe"]) == {"mean", "std"}
    # the final table is the last recorded evaluation, and that is of the checkpointed weights
    assert result.final is not None and set(result.final) >= {"cfe", "coverage", "fairness",
                                                              "energy", "reward"}
    assert result.final == {k: evals[-1][k] for k in result.final}
    learner = ckpt.load_checkpoint(path / "checkpoints" / "latest.pt")[1]["learner"]
    cfg = quick_cfg()
    again = summarize(evaluate_network(cfg, learner["model"], float(learner["alpha"]),
                                       cfg.eval.episodes, cfg.eval.seed))
    for k in result.final:
        assert again[k] == pytest.approx(result.final[k]), k
    assert (path / "training.jsonl").read_text().count("\n") >= 2
    _, payload = ckpt.load_checkpoint(path / "checkpoints" / "latest.pt", expect=quick_cfg())
    assert payload["counters"] == vars(c)
    assert result.restarts["total"] == 0
    names = {comp["name"] for comp in result.components}
    assert {"learner", "shard-0", "shard-1", "rollout-0", "rollout-1", "evaluator"} <= names


def test_distributed_best_pt_holds_the_best_evaluated_weights(first_run):
    """best.pt of a distributed run is a weights-only policy of exactly the weights of its best
    evaluation: evaluating it again gives that evaluation's CFE."""
    path, result, *_ = first_run
    evals = [json.loads(x) for x in (path / "evaluations.jsonl").read_text().splitlines()]
    best = max(evals, key=lambda e: e["cfe"]["mean"])
    cfg, payload = ckpt.load_checkpoint(path / "checkpoints" / "best.pt")
    assert payload["format"] == ckpt.POLICY_FORMAT
    assert payload["card"]["weights_version"] == best["weights_version"]
    again = summarize(evaluate_network(cfg, payload["learner"]["model"],
                                       float(payload["learner"]["alpha"]),
                                       cfg.eval.episodes, cfg.eval.seed))
    assert again["cfe"] == pytest.approx(best["cfe"])


def test_metrics_endpoint_is_scraped_during_training(first_run):
    *_, scraped, _, _ = first_run
    assert scraped, "no progress row after the first update"
    text = scraped[0]
    for name in ("sagmcs_env_steps_total", "sagmcs_learner_updates_total", "sagmcs_learner_alpha",
                 "sagmcs_weights_version", 'sagmcs_replay_size{shard="0"}', "sagmcs_policy_lag_bucket"):
        assert name in text
    value = [ln for ln in text.splitlines() if ln.startswith("sagmcs_env_steps_total ")][0]
    assert float(value.split()[1]) > 0


def test_grpc_status_during_training_lists_components(first_run):
    *_, statuses, _ = first_run
    assert statuses, "no progress row with a gRPC port after the first update"
    status = statuses[0]
    assert status.counters.updates > 0
    components = {c.name: c for c in status.components}
    assert {"learner", "shard-0", "shard-1", "rollout-0", "rollout-1"} <= set(components)
    assert all(c.pid > 0 for c in components.values())


def test_the_learner_runs_on_a_core_of_its_own(first_run):
    from services.run.placement import split_cores
    cores = CORES[first_run[0]]
    plan = split_cores(sorted(os.sched_getaffinity(0))[:2], 2)     # the 2-CPU cluster's cores
    if plan is None:                       # a 1-core machine: nothing to split, nothing pinned
        assert len(set(map(tuple, cores.values()))) == 1
        return
    assert cores["learner"] == list(plan.learner)
    others = {name: cores[name] for name in ("shard-0", "shard-1", "rollout-0", "rollout-1",
                                             "evaluator")}
    assert all(c == list(plan.others) for c in others.values()), others


def test_resume_continues_counters(first_run, tmp_path):
    """Resumes a copy, so the module's other tests see the first run as it ended, in any order."""
    original, first, *_ = first_run
    path = tmp_path / "run"
    shutil.copytree(original, path)
    before = len((path / "training.jsonl").read_text().splitlines())
    _, payload = ckpt.load_checkpoint(path / "checkpoints" / "latest.pt")
    stored = [len(shard["replay"]["rows"]["slot"]) for shard in payload["replay"]["shards"]]
    assert len(stored) == 2 and sum(stored) == payload["counters"]["env_steps"] == 240
    rows = []
    result = train_distributed(quick_cfg(episodes=32), path, resume=True, on_progress=rows.append)
    assert result.counters.episodes == 32 and result.counters.env_steps == 320
    # the shards continue from the checkpoint's contents: no refill wait before the first update
    first_sizes = {}
    for row in rows:
        for index, size in (row.get("replay_size") or {}).items():
            first_sizes.setdefault(int(index), size)
    assert sorted(first_sizes) == [0, 1]
    assert all(first_sizes[i] >= stored[i] for i in (0, 1)), (first_sizes, stored)

    resumed = [json.loads(x) for x in (path / "training.jsonl").read_text().splitlines()[before:]]
    alpha = float(payload["learner"]["alpha"])
    for row in resumed:          # until the learner's first update: the checkpoint's α
        if row["updates"] == payload["counters"]["updates"]:
            assert row["alpha"] == pytest.approx(alpha, rel=1e-5)
    assert result.counters.updates > first.counters.updates
    evals = (path / "evaluations.jsonl").read_text().splitlines()
    assert len(evals) == result.counters.evaluations > first.counters.evaluations


def test_killed_components_are_restarted(cluster, tmp_path):
    """A rollout actor, a replay shard, the learner and the evaluator killed by process id mid-run:
    training goes on, each restart is counted once, the learner resumes from its checkpoint."""
    names = ("rollout-0", "shard-0", "learner", "evaluator")
    killed, updates_at_kill, shard0 = {}, [], {"at_kill": None, "after": []}

    def on_progress(row):
        comps = {c["name"]: c for c in row.get("components", [])}
        if killed:
            shard0["after"].append((comps["shard-0"]["pid"] if comps else 0,
                                    (row.get("replay_size") or {}).get("0")))
        if not killed and row.get("episode", 0) >= 12 and comps \
                and (row.get("replay_size") or {}).get("0", 0) > 0:
            updates_at_kill.append(row["updates"])
            shard0["at_kill"] = (row.get("replay_size") or {}).get("0")
            for name in names:
                killed[name] = comps[name]["pid"]
                assert killed[name] > 0
                os.kill(killed[name], signal.SIGKILL)

    result = train_distributed(quick_cfg("learning.checkpoint_interval_s=0.5", episodes=48),
                               tmp_path / "run", on_progress=on_progress)
    assert killed
    assert result.counters.episodes == 48 and result.counters.updates > updates_at_kill[0]
    assert result.restarts == {"rollout": 1, "shard": 1, "learner": 1, "evaluator": 1, "total": 4}
    comps = {c["name"]: c for c in result.components}
    for name, pid in killed.items():
        assert comps[name]["restarts"] == 1 and comps[name]["pid"] not in (0, pid)
    assert comps["learner"]["recreated"] == 1          # max_restarts=0: re-created, resumed
    assert comps["rollout-1"]["restarts"] == 0 and comps["shard-1"]["restarts"] == 0
    # the restarted shard answered the driver's size polls (that it came back empty is
    # test_a_shard_killed_by_pid_comes_back_empty_under_its_handle's)
    assert shard0["at_kill"], "no size of shard 0 before the kill"
    assert any(pid not in (0, killed["shard-0"]) and size is not None
               for pid, size in shard0["after"]), shard0
    assert result.final is not None
    rows = [json.loads(x) for x in (tmp_path / "run" / "training.jsonl").read_text().splitlines()]
    assert rows[-1]["restarts"]["total"] == 4
    # weights versions and updates never go backwards, the learner's restart included
    for key in ("weights_version", "updates"):
        values = [r[key] for r in rows]
        assert values == sorted(values), (key, values)
    latest = ckpt.load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt")[1]["counters"]
    assert latest["weights_version"] >= max(r["weights_version"] for r in rows)

def _episodes(cfg):
    """One batch of E real episodes played by an untrained network."""
    from sagmcs.env.batched import SagMcsEnv
    from sagmcs.learning.actor import NetworkActor
    from sagmcs.models import build_model
    model = build_model(cfg.model, cfg.env)
    actor = NetworkActor(cfg, model, seed=0)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=cfg.services.envs_per_actor, seed=0)
    episodes, _ = play_episodes(env, actor, 1, model.hidden_size, weights_version=3)
    return episodes, model.hidden_size


def test_learner_splits_a_batch_across_shards():
    assert split(10, 3) == [4, 3, 3] and sum(split(7, 2)) == 7


def test_a_restored_shard_serves_samples_at_once_and_keeps_its_ratio(cluster):
    """A re-created shard loaded with a checkpointed one's state samples without a refill (a new
    shard times out below min_size) and goes on with the saved shard's replay-ratio credit."""
    cfg = quick_cfg()
    episodes, hidden = _episodes(cfg)                  # 2 episodes of 10 steps
    saved = ReplayShard.remote(cfg, 0, 200, hidden, 20, 1.0, 10.0)
    fresh = ReplayShard.remote(cfg, 0, 200, hidden, 20, 1.0, 10.0)
    restored = ReplayShard.remote(cfg, 0, 200, hidden, 20, 1.0, 10.0)
    try:
        assert ray.get(saved.insert.remote(episodes, 1.0)) is True  # 20 steps, credit 10
        assert ray.get(saved.sample.remote(4, 0.2)) is not None     # credit 6
        assert ray.get(restored.restore.remote(ray.get(saved.state.remote()))) == 20
        assert ray.get(fresh.sample.remote(4, 0.2)) is None
        batch = ray.get(restored.sample.remote(4, 0.2))
        assert batch["actions"].shape[0] == 4 and (batch["weights_version"] == 3).all()
        assert ray.get(restored.sample.remote(4, 0.2)) is None     # credit 2, as the saved one's
        stats = ray.get(restored.stats.remote())
        assert stats["size"] == 20 and stats["episodes"] == 2 and stats["inserted_steps"] == 20
    finally:
        for shard in (saved, fresh, restored):
            ray.kill(shard)


def test_a_shard_killed_by_pid_comes_back_empty_under_its_handle(cluster):
    """Ray restarts a killed shard (max_restarts) under the same handle, with nothing in it: the
    driver's polls then report the refill, and the learner samples what the actors write anew."""
    cfg = quick_cfg()
    episodes, hidden = _episodes(cfg)                  # 2 episodes of 10 steps
    shard = ReplayShard.remote(cfg, 0, 200, hidden, 20, 1.0, 10.0)
    try:
        assert ray.get(shard.insert.remote(episodes, 1.0)) is True
        before = ray.get(shard.stats.remote())
        assert before["size"] == 20
        os.kill(before["pid"], signal.SIGKILL)
        deadline, after = time.monotonic() + 120, None
        while after is None and time.monotonic() < deadline:
            try:
                after = ray.get(shard.stats.remote(), timeout=30)
            except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
                time.sleep(0.2)                        # still the dead process, or restarting
        assert after is not None, "the killed shard never answered again"
        assert after["pid"] != before["pid"]
        assert after["size"] == 0 and after["episodes"] == 0 and after["inserted_steps"] == 0
        assert ray.get(shard.insert.remote(episodes, 1.0)) is True
        assert ray.get(shard.stats.remote())["size"] == 20
    finally:
        ray.kill(shard)


def test_replay_shard_rate_limits_with_timeouts(cluster):
    cfg = quick_cfg()
    episodes, hidden = _episodes(cfg)                  # 2 episodes of 10 steps
    shard = ReplayShard.remote(cfg, 0, 200, hidden, 20, 1.0, 10.0)
    try:
        assert ray.get(shard.sample.remote(4, 0.2)) is None        # below min_size: times out
        assert ray.get(shard.insert.remote(episodes, 1.0)) is True  # 20 steps, credit 10
        batch = ray.get(shard.sample.remote(8, 0.2))
        assert batch["actions"].shape[0] == 8 and (batch["weights_version"] == 3).all()
        assert ray.get(shard.sample.remote(8, 0.2)) is None        # credit 2: inserts lag
        assert ray.get(shard.insert.remote(episodes, 1.0)) is True  # credit 22
        assert ray.get(shard.insert.remote(episodes, 0.2)) is False  # samples lag: times out
        waiting = shard.insert.remote(episodes, 10.0)               # blocks ...
        time.sleep(0.3)
        assert ray.get(shard.sample.remote(8, 1.0)) is not None     # ... until a sample frees it
        assert ray.get(waiting, timeout=10) is True
        stats = ray.get(shard.stats.remote())
        assert stats["size"] == 60 and stats["inserts"] == 3 and stats["samples"] == 2
        assert stats["insert_timeouts"] == 1 and stats["sample_timeouts"] == 2
        both = concat_batches([batch, ray.get(shard.sample.remote(4, 1.0))])
        assert both["actions"].shape[0] == 12 and both["obs"]["local"].shape[0] == 12
    finally:
        ray.kill(shard)



def test_the_learner_trains_on_a_chunk_of_batches_per_sample_call(cluster, tmp_path):
    from services.actors.learner import LearnerActor
    from services.actors.weights import WeightsStore
    cfg = quick_cfg("services.sample_batches=4", "services.num_shards=1")
    episodes, hidden = _episodes(cfg)                  # 2 episodes of 10 steps
    shard = ReplayShard.remote(cfg, 0, 400, hidden, 33, 100.0, 1e6)
    store = WeightsStore.remote()
    learner = LearnerActor.remote(cfg, str(tmp_path), store, [shard])
    try:
        for _ in range(2):                             # 40 steps: a chunk is 32 rows
            assert ray.get(shard.insert.remote(episodes, 1.0)) is True
        out = ray.get(learner.train.remote(8, 60.0))
        assert out["done"] == 8 and out["sample_failures"] == 0
        stats = ray.get(shard.stats.remote())
        # 8 updates from chunks of 4 batches (32 rows a call): the second chunk is collected at
        # the first's last batch (update 4), the third at update 8, the fourth is in flight
        assert 3 <= stats["samples"] <= 4
        assert stats["sampled_transitions"] == stats["samples"] * 4 * cfg.learning.batch_size
    finally:
        for handle in (learner, store, shard):
            ray.kill(handle)

def test_an_averaged_policy_is_published_beside_the_acting_weights(cluster, tmp_path):
    """With learning.policy_average the store holds both: rollout actors fetch the acting
    weights, the evaluator (and the gRPC API) the averaged ones; without it both ask get the
    acting weights."""
    from services.actors.learner import LearnerActor
    from services.actors.weights import ACTING, EVALUATION, WeightsStore, fetch_weights
    cfg = quick_cfg("services.sample_batches=4", "services.num_shards=1",
                    "learning.policy_average=0.5", "learning.lr=0.01")
    episodes, hidden = _episodes(cfg)
    shard = ReplayShard.remote(cfg, 0, 400, hidden, 33, 100.0, 1e6)
    store = WeightsStore.remote()
    learner = LearnerActor.remote(cfg, str(tmp_path), store, [shard])
    try:
        for _ in range(2):
            assert ray.get(shard.insert.remote(episodes, 1.0)) is True
        assert ray.get(learner.train.remote(6, 60.0))["done"] == 6
        version = ray.get(learner.publish.remote())
        acting, evaluated = (fetch_weights(store, -2, which=which) for which in (ACTING, EVALUATION))
        assert acting[0] == evaluated[0] == version == 6
        assert set(acting[2]) == set(evaluated[2])
        assert any(not torch.equal(acting[2][k], evaluated[2][k]) for k in acting[2])
        only = WeightsStore.remote()
        ray.get(only.set.remote([ray.put({"w": torch.ones(2)})], 1, 0.1))
        assert torch.equal(fetch_weights(only, -2, which=EVALUATION)[2]["w"], torch.ones(2))
    finally:
        for handle in (learner, store, shard):
            ray.kill(handle)


@pytest.mark.parametrize("interval, least, most", [(1000, 8, 8), (3, 3, 7)])
def test_the_shards_compute_the_target_values_the_learner_trains_on(cluster, tmp_path, interval,
                                                                    least, most):
    from services.actors.learner import LearnerActor
    from services.actors.weights import WeightsStore
    cfg = quick_cfg("services.sample_batches=4", "services.num_shards=1",
                    f"learning.target_update_interval={interval}")
    episodes, hidden = _episodes(cfg)
    shard = ReplayShard.remote(cfg, 0, 400, hidden, 33, 100.0, 1e6)
    store = WeightsStore.remote()
    learner = LearnerActor.remote(cfg, str(tmp_path), store, [shard], shard_targets=True)
    try:
        for _ in range(2):
            assert ray.get(shard.insert.remote(episodes, 1.0)) is True
        out = ray.get(learner.train.remote(8, 60.0))
        assert out["done"] == 8 and out["sample_failures"] == 0
        # with a target copy every 3 updates, the 4th update's batch (of the first chunk, made
        # with target 0) is of an older target than the learner's: it computes that one itself
        assert least <= out["timings"].targets_from_shards <= most
        batch = ray.get(shard.sample.remote(4, 1.0))
        assert (batch["target_version"] == 8 // interval).all()
        assert batch["target_q"].shape[0] == 4 and np.isfinite(batch["target_q"]).all()
    finally:
        for handle in (learner, store, shard):
            ray.kill(handle)


@ray.remote(max_concurrency=4)
class GatedStore:
    """A weights store that holds every hand-over after the first until released."""

    def __init__(self):
        self.gate, self.versions = threading.Event(), []

    def set(self, ref_list, version, alpha):
        if self.versions:
            self.gate.wait(60)
        self.versions.append(version)

    def release(self):
        self.gate.set()

    def seen(self):
        return list(self.versions)


def test_the_learner_trains_on_while_the_store_takes_its_weights(cluster, tmp_path):
    from services.actors.learner import LearnerActor
    cfg = quick_cfg("services.num_shards=1", "services.sample_batches=1")
    episodes, hidden = _episodes(cfg)
    shard = ReplayShard.remote(cfg, 0, 400, hidden, 9, 100.0, 1e6)
    store = GatedStore.remote()
    learner = LearnerActor.remote(cfg, str(tmp_path), store, [shard], publish_every=2)
    try:
        assert ray.get(shard.insert.remote(episodes, 1.0)) is True
        out = ray.get(learner.train.remote(3, 60.0), timeout=60)
        # the weights of update 2 were offered and not yet taken: training went on past them
        assert out["done"] == 3 and out["weights_version"] == 0
        assert ray.get(store.seen.remote()) == [0]
        ray.get(store.release.remote())
        assert ray.get(learner.publish.remote(), timeout=60) == 3
        assert ray.get(store.seen.remote()) == [0, 2, 3]
    finally:
        for handle in (learner, store, shard):
            ray.kill(handle)


def test_serial_and_distributed_runs_write_the_same_files(first_run, tmp_path):
    """The same config trained serially and on Ray: the same run-directory layout, the same kinds
    of records, checkpoints and best.pt, the policy of every evaluation kept
    (``eval.keep_policies``), and the same replay ratio (samples per inserted step)."""
    path, result, *_ = first_run
    serial = train_serial(with_episodes(quick_cfg("eval.keep_policies=true"), 24), tmp_path / "serial")

    def files(run):
        return sorted(str(p.relative_to(run)) for p in run.rglob("*")
                      if p.is_file() and p.parent.name != "evaluated")

    for run in (path, tmp_path / "serial"):
        evals = [json.loads(x) for x in (run / "evaluations.jsonl").read_text().splitlines()]
        kept = sorted(p.name for p in (run / "checkpoints" / "evaluated").iterdir())
        assert kept == sorted({f"u{e['updates']:07d}.pt" for e in evals}) and kept
        _, last = ckpt.load_checkpoint(run / "checkpoints" / "evaluated" / kept[-1])
        assert last["card"]["evaluation"]["updates"] == max(e["updates"] for e in evals)
    assert files(path) == files(tmp_path / "serial") == [
        "checkpoints/best.pt", "checkpoints/latest.pt", "config.json", "evaluations.jsonl",
        "training.jsonl"]
    for name in ("evaluations.jsonl", "training.jsonl"):
        ours = json.loads((tmp_path / "serial" / name).read_text().splitlines()[-1])
        theirs = json.loads((path / name).read_text().splitlines()[-1])
        assert set(ours) <= set(theirs), set(ours) - set(theirs)
    for run in (path, tmp_path / "serial"):
        _, best = ckpt.load_checkpoint(run / "checkpoints" / "best.pt")
        assert best["format"] == ckpt.POLICY_FORMAT
        assert {"counters", "evaluation", "weights_version"} <= set(best["card"])
        _, latest = ckpt.load_checkpoint(run / "checkpoints" / "latest.pt")
        assert {"learner", "counters", "rng", "config"} <= set(latest)
        assert {"numpy", "torch"} <= set(latest["rng"])
    cfg = quick_cfg()
    spi, B, S = cfg.replay.samples_per_insert, cfg.learning.batch_size, 2
    assert serial.counters.env_steps == result.counters.env_steps == 240
    credit = (240 - cfg.replay.min_size) * spi          # transitions the ratio allows
    assert serial.counters.updates == int((credit + B) // B)   # its limiter: one batch of slack
    # each shard's limiter lets sampling run ahead or behind by its error buffer
    buffer = spi * max(cfg.services.envs_per_actor * cfg.env.episode_length, B) * 2.0
    assert abs(result.counters.updates * B - credit) <= S * buffer, result.counters.updates
