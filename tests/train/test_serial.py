"""The serial trainer: run directory, checkpoints, resume, determinism, refusals."""

import errno
import json

import pytest
import torch

from sagmcs.config import load_config
from sagmcs.models import ABLATIONS
from sagmcs.train import checkpoint as ckpt
from sagmcs.train.rundir import RunDirError
from sagmcs.train.serial import train_serial, with_episodes

QUICK = ["env.episode_length=10", "replay.min_size=20", "learning.batch_size=8",
         "eval.episodes=2", "eval.interval_updates=8", "learning.updates_per_episode=2"]


def quick_cfg(*extra, episodes=4):
    return with_episodes(load_config("tiny", QUICK + list(extra)), episodes)


def test_run_directory_contents(tmp_path):
    result = train_serial(quick_cfg(), tmp_path / "run")
    run = tmp_path / "run"
    stored = json.loads((run / "config.json").read_text())
    assert len(stored["config_hash"]) == 16 and stored["env"]["episode_length"] == 10
    evals = [json.loads(x) for x in (run / "evaluations.jsonl").read_text().splitlines()]
    assert evals and evals[-1]["updates"] == result.counters.updates > 0
    for key in ("step", "episode", "weights_version", "reward", "cfe", "coverage", "fairness", "energy"):
        assert key in evals[-1]
    assert set(evals[-1]["cfe"]) == {"mean", "std"}
    assert (run / "checkpoints" / "latest.pt").is_file()
    best = max(evals, key=lambda e: e["cfe"]["mean"])
    _, payload = ckpt.load_checkpoint(run / "checkpoints" / "best.pt")
    assert payload["counters"]["updates"] == best["updates"]
    assert result.counters.episodes == 4 and result.counters.env_steps == 40
    assert result.final is not None and result.final["cfe"]["mean"] >= 0
    assert not list(run.rglob("*.tmp"))


def test_resume_continues_counters(tmp_path):
    first = train_serial(quick_cfg(episodes=4), tmp_path / "run")
    second = train_serial(quick_cfg(episodes=8), tmp_path / "run", resume=True)
    assert second.counters.episodes == 8 and second.counters.env_steps == 80
    assert second.counters.updates > first.counters.updates
    evals = (tmp_path / "run" / "evaluations.jsonl").read_text().splitlines()
    assert len(evals) == second.counters.evaluations


def test_same_seed_same_run(tmp_path):
    a = train_serial(quick_cfg(), tmp_path / "a")
    b = train_serial(quick_cfg(), tmp_path / "b")
    assert a.final == b.final
    wa = ckpt.load_checkpoint(tmp_path / "a" / "checkpoints" / "latest.pt")[1]["learner"]["model"]
    wb = ckpt.load_checkpoint(tmp_path / "b" / "checkpoints" / "latest.pt")[1]["learner"]["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    train_serial(quick_cfg("learning.seed=1"), tmp_path / "c")
    wc = ckpt.load_checkpoint(tmp_path / "c" / "checkpoints" / "latest.pt")[1]["learner"]["model"]
    assert not all(torch.equal(wa[k], wc[k]) for k in wa)


def test_run_dir_refusals(tmp_path):
    train_serial(quick_cfg(episodes=2), tmp_path / "run")
    with pytest.raises(RunDirError, match="already holds a run"):
        train_serial(quick_cfg(episodes=2), tmp_path / "run")
    with pytest.raises(RunDirError, match="learning.lr"):
        train_serial(quick_cfg("learning.lr=0.5", episodes=4), tmp_path / "run", resume=True)
    with pytest.raises(RunDirError, match="holds no run"):
        train_serial(quick_cfg(), tmp_path / "empty", resume=True)


def test_checkpoint_refusals(tmp_path):
    train_serial(quick_cfg(episodes=2), tmp_path / "run")
    path = tmp_path / "run" / "checkpoints" / "latest.pt"
    cfg, payload = ckpt.load_checkpoint(path, expect=quick_cfg())
    assert payload["counters"]["episodes"] == 2 and cfg.env.episode_length == 10
    with pytest.raises(ckpt.CheckpointError, match="no such file"):
        ckpt.load_checkpoint(tmp_path / "nope.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ckpt.CheckpointError, match="truncated or corrupt"):
        ckpt.load_checkpoint(truncated)
    with pytest.raises(ckpt.CheckpointError, match="model.hidden"):
        ckpt.load_checkpoint(path, expect=quick_cfg("model.hidden=64"))
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(ckpt.CheckpointError):
        ckpt.load_checkpoint(garbage)


def test_interrupt_writes_final_checkpoint(tmp_path):
    def stop(_row):
        raise KeyboardInterrupt

    result = train_serial(quick_cfg(episodes=8), tmp_path / "run", on_progress=stop)
    assert result.interrupted and result.counters.episodes == 2
    _, payload = ckpt.load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt")
    assert payload["counters"]["episodes"] == 2


@pytest.mark.parametrize("variant", ["dqn", "dgn", "maac", *ABLATIONS])
def test_every_kind_and_ablation_trains(tmp_path, variant):
    if variant in ABLATIONS:
        extra = [f"model.{k}={str(v).lower()}" for k, v in ABLATIONS[variant].items()]
    else:
        extra = [f"model.kind={variant}"]
    result = train_serial(quick_cfg(*extra, episodes=4), tmp_path / "run")
    assert result.counters.updates > 0 and result.final is not None
    history = [json.loads(x) for x in (tmp_path / "run" / "training.jsonl").read_text().splitlines()]
    assert all(row.get("loss") is None or row["loss"] == row["loss"] for row in history)  # no NaN


def test_resume_without_a_checkpoint_is_refused(tmp_path):
    """A run whose latest.pt is gone would restart at zero and append to the old records."""
    train_serial(quick_cfg(episodes=4), tmp_path / "run")
    (tmp_path / "run" / "checkpoints" / "latest.pt").unlink()
    before = (tmp_path / "run" / "evaluations.jsonl").read_bytes()
    with pytest.raises(RunDirError, match="no checkpoint"):
        train_serial(quick_cfg(episodes=8), tmp_path / "run", resume=True)
    assert (tmp_path / "run" / "evaluations.jsonl").read_bytes() == before


def test_first_checkpoint_right_after_the_first_updates(tmp_path):
    path = tmp_path / "run" / "checkpoints" / "latest.pt"
    seen = []

    def look(row):
        if row["updates"] > 0 and not seen:
            seen.append((row["updates"], path.is_file()))
            raise KeyboardInterrupt      # "killed": only the early checkpoint would exist

    train_serial(quick_cfg(episodes=8), tmp_path / "run", on_progress=look,
                 checkpoint_every_s=1e9)
    assert seen and seen[0][1], "no checkpoint before the first updates were reported"


def test_a_failed_checkpoint_write_keeps_the_previous_one(tmp_path, monkeypatch):
    """A full disk during a periodic checkpoint: the trainer stops with the OSError, latest.pt
    is the previous one, whole, and no temp file is left."""
    real = ckpt.atomic_write
    written = []

    def disk_full_after_the_first(path, write):
        if path.name == "latest.pt" and written:
            def partial(f):
                f.write(b"half a checkpoint")
                raise OSError(errno.ENOSPC, "No space left on device")
            return real(path, partial)
        if path.name == "latest.pt":
            written.append(path)
        return real(path, write)

    monkeypatch.setattr(ckpt, "atomic_write", disk_full_after_the_first)
    with pytest.raises(OSError, match="No space left"):
        train_serial(quick_cfg(episodes=8), tmp_path / "run", checkpoint_every_s=0.0)
    _, payload = ckpt.load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt")
    assert payload["counters"]["episodes"] > 0
    assert not list((tmp_path / "run").rglob("*.tmp"))


def test_resume_after_a_torn_record(tmp_path):
    """A kill mid-write leaves evaluations.jsonl without its last newline; the resumed run
    sets the torn line aside instead of gluing its first record to it."""
    train_serial(quick_cfg(episodes=4), tmp_path / "run")
    evaluations = tmp_path / "run" / "evaluations.jsonl"
    lines = evaluations.read_text().splitlines()
    evaluations.write_text("\n".join(lines[:-1] + [lines[-1][:40]]))
    train_serial(quick_cfg(episodes=8), tmp_path / "run", resume=True)
    rows = [json.loads(x) for x in evaluations.read_text().splitlines()]   # every line parses
    assert rows[:len(lines) - 1] == [json.loads(x) for x in lines[:-1]] and len(rows) >= len(lines)
    assert all(a["updates"] < b["updates"] for a, b in zip(rows, rows[1:]))
    assert (tmp_path / "run" / "evaluations.jsonl.torn").read_text() == lines[-1][:40] + "\n"
