"""Shared fixtures of the service tests: one short serial training run (read it, never write it;
tests that append evaluations work on a copy) and helpers for servers on 127.0.0.1."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from sagmcs.config import load_config
from sagmcs.config import with_episodes
from sagmcs.train.serial import train_serial

#: A few seconds of training on the tiny preset: 8 episodes of 10 steps, 16 updates,
#: evaluations at 8 and 16 updates (the same quick settings as tests/train/test_serial.py).
QUICK = ["env.episode_length=10", "replay.min_size=20", "learning.batch_size=8",
         "eval.episodes=2", "eval.interval_updates=8", "replay.samples_per_insert=1.6"]
EPISODES = 8


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory):
    """(run directory, TrainResult) of a finished quick run. Read-only."""
    path = tmp_path_factory.mktemp("services") / "run"
    result = train_serial(with_episodes(load_config("tiny", QUICK), EPISODES), path)
    assert result.counters.evaluations >= 2
    return path, result


@pytest.fixture
def run_copy(trained_run, tmp_path) -> Path:
    """A private copy of the trained run directory (tests may append to it)."""
    return Path(shutil.copytree(trained_run[0], tmp_path / "run"))

