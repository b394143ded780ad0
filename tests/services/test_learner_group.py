"""A learner group in the service (``services.num_learners=2``) on a real local Ray cluster: it
trains to the end, and a rank killed mid-run takes the group back to its last checkpoint (the
restart counted, weights versions never backwards)."""

from __future__ import annotations

import json
import os
import signal

import psutil
import pytest
import ray

from sagmcs.config import load_config, with_episodes
from sagmcs.train import checkpoint as ckpt
from services.run.launch import start_ray, train_distributed

pytestmark = pytest.mark.slow

QUICK = ["env.episode_length=10", "replay.min_size=20", "learning.batch_size=8",
         "eval.episodes=2", "eval.interval_updates=40", "replay.samples_per_insert=1.6",
         "services.num_actors=2", "services.num_shards=2", "services.num_learners=2"]


@pytest.fixture(scope="module")
def cluster():
    start_ray(num_cpus=2)
    try:
        yield
    finally:
        ray.shutdown()


def learner_ranks() -> list[int]:
    """Pids of the learner actor processes of this test's cluster (Ray titles them after the
    class; the local cluster's processes descend from this one, another test's do not)."""
    out = []
    for p in psutil.Process().children(recursive=True):
        try:
            cmdline = p.cmdline()
        except psutil.Error:
            continue
        if cmdline and cmdline[0].startswith("ray::LearnerActor"):
            out.append(p.pid)
    return out


def test_a_killed_rank_takes_the_group_back_to_its_checkpoint(cluster, tmp_path):
    run = tmp_path / "run"
    killed = {}

    def on_progress(row):
        comps = {c["name"]: c for c in row.get("components", [])}
        if killed or row.get("episode", 0) < 12 or not comps \
                or not (run / "checkpoints" / "latest.pt").is_file():
            return
        rank0 = comps["learner"]["pid"]
        peers = [pid for pid in learner_ranks() if pid != rank0]
        assert len(peers) == 1, (rank0, learner_ranks())     # the group: rank 0 and one more
        assert comps["learner-rank1"]["pid"] == peers[0]        # status shows each rank
        killed.update(rank0=rank0, peer=peers[0], updates=row["updates"])
        os.kill(peers[0], signal.SIGKILL)

    cfg = with_episodes(load_config("tiny", QUICK + ["learning.checkpoint_interval_s=0.5"]), 48)
    result = train_distributed(cfg, run, on_progress=on_progress)
    assert killed, "the run ended before the kill"
    assert result.counters.episodes == 48 and result.counters.updates > killed["updates"]
    assert result.restarts["learner"] == 1 and result.restarts["total"] == 1
    comps = {c["name"]: c for c in result.components}
    learner, rank1 = comps["learner"], comps["learner-rank1"]
    assert learner["recreated"] == 1 and learner["pid"] not in (0, killed["rank0"])
    assert rank1["pid"] not in (0, killed["peer"], learner["pid"]) and rank1["restarts"] == 1
    rows = [json.loads(x) for x in (run / "training.jsonl").read_text().splitlines()]
    for key in ("weights_version", "updates"):
        values = [r[key] for r in rows]
        assert values == sorted(values), (key, values)
    assert rows[-1]["restarts"]["learner"] == 1
    # rank 0's seconds in the group's all-reduce: some, and a part of its update seconds
    waits = [(r["learner_group_wait_s"], r["learner_update_s"]) for r in rows]
    assert any(w > 0 for w, _ in waits) and all(0 <= w <= u for w, u in waits), waits
    assert result.final is not None
    latest = ckpt.load_checkpoint(run / "checkpoints" / "latest.pt")[1]["counters"]
    assert latest["episodes"] == 48 and latest["weights_version"] >= rows[-1]["weights_version"]
