"""A run's curves in TensorBoard: what training.jsonl and evaluations.jsonl record, as scalars
against the updates, read back with TensorBoard's own event reader."""

import json

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sagmcs.config import load_config
from sagmcs.train.serial import train_serial

QUICK = ["env.episode_length=10", "replay.min_size=20", "learning.batch_size=8",
         "eval.episodes=2", "eval.interval_updates=8", "replay.samples_per_insert=1.6",
         "learning.episodes=8"]


def scalars(run):
    events = EventAccumulator(str(run / "tensorboard"))
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


def test_tensorboard_has_the_runs_records(tmp_path):
    cfg = load_config("tiny", QUICK)
    train_serial(cfg, tmp_path / "run", tensorboard=True)
    tb = scalars(tmp_path / "run")
    evals = [json.loads(x) for x in (tmp_path / "run" / "evaluations.jsonl").read_text().splitlines()]
    assert [s for s, _ in tb["eval/cfe"]] == [e["updates"] for e in evals]
    assert [round(v, 5) for _, v in tb["eval/cfe"]] == [round(e["cfe"]["mean"], 5) for e in evals]
    rows = [json.loads(x) for x in (tmp_path / "run" / "training.jsonl").read_text().splitlines()]
    assert [s for s, _ in tb["train/episodes"]] == [r["updates"] for r in rows]
    assert "train/loss" in tb and "eval/coverage" in tb


def test_runs_without_the_flag_write_no_tensorboard_files(tmp_path):
    train_serial(load_config("tiny", QUICK[:-1] + ["learning.episodes=2"]), tmp_path / "run")
    assert not (tmp_path / "run" / "tensorboard").exists()
