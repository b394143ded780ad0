"""The serial trainer: run directory, checkpoints, resume, determinism, refusals."""

import copy
import errno
import json
import math

import numpy as np
import pytest
import torch

from sagmcs.config import load_config
from sagmcs.env.metrics import summarize
from sagmcs.learning.learner import make_learner
from sagmcs.models import ABLATIONS
from sagmcs.train import checkpoint as ckpt
from sagmcs.train import builder
from sagmcs.train.rundir import RunDirError
from sagmcs.config import with_episodes
from sagmcs.train.builder import evaluate_network
from sagmcs.train.serial import train_serial

QUICK = ["env.episode_length=10", "replay.min_size=20", "learning.batch_size=8",
         "eval.episodes=2", "eval.interval_updates=8", "replay.samples_per_insert=1.6"]


def quick_cfg(*extra, episodes=4):
    return with_episodes(load_config("tiny", QUICK + list(extra)), episodes)


def assert_same_state(a, b, where="state"):
    """a and b hold the same keys and the same values: tensors and arrays element by element (and
    dtype), nested dicts / lists (optimizer states, RNG states) recursively."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape, where
        assert torch.equal(a, b), f"{where} differs"
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (where, sorted(map(str, a)),
                                                          sorted(map(str, b)))
        for k in a:
            assert_same_state(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


def test_keep_policies_keeps_each_evaluated_policy_and_it_scores_as_recorded(tmp_path):
    run = tmp_path / "run"
    cfg = quick_cfg("eval.keep_policies=true", "eval.interval_updates=4", episodes=12)
    train_serial(cfg, run)
    evals = [json.loads(x) for x in (run / "evaluations.jsonl").read_text().splitlines()]
    kept = sorted((run / "checkpoints" / "evaluated").iterdir())
    assert [p.name for p in kept] == [f"u{e['updates']:07d}.pt" for e in evals] and len(kept) >= 2
    first_cfg, payload = ckpt.load_checkpoint(kept[0])
    assert payload["card"]["evaluation"]["updates"] == evals[0]["updates"]
    again = evaluate_network(first_cfg, ckpt.policy_state(payload), float(payload["alpha"]),
                             cfg.eval.episodes, cfg.eval.seed)
    assert float(np.mean(again["cfe"])) == pytest.approx(evals[0]["cfe"]["mean"])


def test_a_resumed_run_may_start_keeping_its_evaluated_policies(tmp_path):
    run = tmp_path / "run"
    train_serial(quick_cfg("eval.interval_updates=4", episodes=8), run)
    before = len((run / "evaluations.jsonl").read_text().splitlines())
    assert not (run / "checkpoints" / "evaluated").exists()
    train_serial(quick_cfg("eval.interval_updates=4", "eval.keep_policies=true", episodes=16), run,
                 resume=True)
    evals = [json.loads(x) for x in (run / "evaluations.jsonl").read_text().splitlines()]
    kept = sorted(p.name for p in (run / "checkpoints" / "evaluated").iterdir())
    assert kept and kept == [f"u{e['updates']:07d}.pt" for e in evals[before:]]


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
    # the final table is the last recorded evaluation, and that is of the checkpointed weights
    assert result.final is not None and set(result.final) >= {"cfe", "coverage", "fairness"}
    assert result.final == {k: evals[-1][k] for k in result.final}
    learner = ckpt.load_checkpoint(run / "checkpoints" / "latest.pt")[1]["learner"]
    cfg = quick_cfg()
    again = summarize(evaluate_network(cfg, learner["model"], float(learner["alpha"]),
                                       cfg.eval.episodes, cfg.eval.seed))
    assert {k: again[k] for k in result.final} == result.final
    assert not list(run.rglob("*.tmp"))


def test_an_averaged_policy_is_what_is_evaluated_kept_and_exported(tmp_path):
    cfg = quick_cfg("learning.policy_average=0.5", "learning.lr=0.01")
    result = train_serial(cfg, tmp_path / "run")
    checkpoints = tmp_path / "run" / "checkpoints"
    _, payload = ckpt.load_checkpoint(checkpoints / "latest.pt")
    learner = payload["learner"]
    policy = ckpt.policy_state(payload)
    assert policy is learner["policy"]
    assert any(not torch.equal(policy[k], learner["model"][k]) for k in policy)
    # the run's final table is of the averaged weights, and so is what export writes
    again = summarize(evaluate_network(cfg, policy, float(learner["alpha"]), cfg.eval.episodes,
                                       cfg.eval.seed))
    assert {k: again[k] for k in result.final} == result.final
    exported = ckpt.load_checkpoint(ckpt.export_policy(checkpoints / "latest.pt",
                                                       tmp_path / "policy.pt"))[1]
    assert all(torch.equal(exported["learner"]["model"][k], policy[k]) for k in policy)
    # best.pt holds the averaged weights its evaluation scored (a weights-only policy file)
    best = ckpt.load_checkpoint(checkpoints / "best.pt")[1]
    record = best["card"]["evaluation"]
    scored = summarize(evaluate_network(cfg, ckpt.policy_state(best), float(best["learner"]["alpha"]),
                                        cfg.eval.episodes, cfg.eval.seed))
    assert scored["cfe"] == record["cfe"]


def test_resume_continues_counters(tmp_path):
    first = train_serial(quick_cfg(episodes=4), tmp_path / "run")
    second = train_serial(quick_cfg(episodes=8), tmp_path / "run", resume=True)
    assert second.counters.episodes == 8 and second.counters.env_steps == 80
    assert second.counters.updates > first.counters.updates
    evals = (tmp_path / "run" / "evaluations.jsonl").read_text().splitlines()
    assert len(evals) == second.counters.evaluations


def test_a_resumed_run_records_the_checkpointed_temperature_before_its_first_update(tmp_path,
                                                                                    capsys):
    """Without the replay in the checkpoint (learning.checkpoint_replay=false, as an older
    checkpoint) it refills after a resume (min_size 40 = two episode batches), with a one-line
    notice, so the first resumed record comes before any update: its α is the checkpoint's, not
    alpha_init."""
    cfg = quick_cfg("replay.min_size=40", "learning.alpha_init=0.3",
                    "learning.checkpoint_replay=false", episodes=6)
    train_serial(with_episodes(cfg, 6), tmp_path / "run")
    _, payload = ckpt.load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt")
    before = [json.loads(x) for x in (tmp_path / "run" / "training.jsonl").read_text().splitlines()]
    assert before[-1]["updates"] > 0 and before[-1]["alpha"] != pytest.approx(0.3)
    assert "replay" not in payload
    capsys.readouterr()
    train_serial(with_episodes(cfg, 8), tmp_path / "run", resume=True)
    notice = capsys.readouterr().err.splitlines()
    assert len(notice) == 1 and "holds no replay" in notice[0] and "refills" in notice[0]
    rows = [json.loads(x) for x in (tmp_path / "run" / "training.jsonl").read_text().splitlines()]
    first = rows[len(before)]
    assert first["episode"] == 8 and first["updates"] == before[-1]["updates"]   # none yet
    assert first["alpha"] == pytest.approx(before[-1]["alpha"])
    assert payload["counters"]["updates"] == first["updates"]


def test_a_resume_asking_for_fewer_episodes_than_played_is_refused_and_changes_nothing(tmp_path):
    train_serial(quick_cfg(episodes=4), tmp_path / "run")
    files = {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir() if p.is_file()}
    with pytest.raises(RunDirError, match=r"--episodes: learning.episodes 2 is fewer than the 4 "):
        train_serial(quick_cfg(episodes=2), tmp_path / "run", resume=True)
    assert files == {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir() if p.is_file()}
    again = train_serial(quick_cfg(episodes=4), tmp_path / "run", resume=True)   # the same total:
    assert again.counters.episodes == 4                                           # nothing to play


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
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(ckpt.CheckpointError, match="empty.pt is empty$"):
        ckpt.load_checkpoint(empty)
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
    losses = [row["loss"] for row in history if row.get("loss") is not None]
    assert losses and all(math.isfinite(x) for x in losses), losses    # no NaN, no ±inf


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

    train_serial(quick_cfg("learning.checkpoint_interval_s=1e9", episodes=8), tmp_path / "run",
                 on_progress=look)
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
        train_serial(quick_cfg("learning.checkpoint_interval_s=0", episodes=8), tmp_path / "run")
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


# ------------------------------------------------------------------ resume restores the learner

def test_a_checkpointed_learner_loads_back_tensor_by_tensor(tmp_path):
    """make_learner + load_state_dict(checkpoint) gives the checkpoint's model, target network,
    Adam moments, α and its optimizer, and update count, exactly."""
    cfg = quick_cfg()
    result = train_serial(cfg, tmp_path / "run")
    _, payload = ckpt.load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt", expect=cfg)
    saved = payload["learner"]
    assert saved["updates"] == result.counters.updates > 0
    assert set(saved) == {"model", "target", "optimizer", "alpha", "alpha_optimizer", "updates"}
    assert saved["optimizer"]["state"] and saved["alpha_optimizer"]["state"]   # Adam moments
    learner = make_learner(cfg)
    fresh = copy.deepcopy(learner.state_dict())
    with pytest.raises(AssertionError):      # the comparison below is not vacuous
        assert_same_state(fresh, saved, "fresh learner")
    learner.load_state_dict(saved)
    assert_same_state(learner.state_dict(), saved, "learner")
    assert learner.updates == result.counters.updates
    assert learner.temperature == float(saved["alpha"])
    assert_same_state(learner.policy_weights(), saved["model"], "policy weights")


def test_resume_starts_from_the_checkpointed_learner_and_rng_states(tmp_path, monkeypatch):
    """What the resumed trainer holds before its first new step, compared with the checkpoint:
    the learner state (as state_dict), the actor's, the sampling and torch RNG states."""
    # target_update_interval 3: the checkpointed target network is not the initial one
    cfg = quick_cfg("learning.target_update_interval=3", episodes=8)
    first = train_serial(with_episodes(cfg, 4), tmp_path / "run")
    _, payload = ckpt.load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt", expect=cfg)
    learners, actors, seen = [], [], {}

    def capture_learner(c):
        learners.append(make_learner(c))
        return learners[-1]

    monkeypatch.setattr(builder, "make_learner", capture_learner)

    class Actor(builder.NetworkActor):
        def __init__(self, *args, **kw):
            super().__init__(*args, **kw)
            actors.append(self)

        def load_weights(self, weights, version, alpha=None):
            if self is actors[0] and "learner" not in seen:   # right after the restore
                seen["learner"] = copy.deepcopy(learners[0].state_dict())
                seen["actor_rng"] = copy.deepcopy(self.rng.bit_generator.state)
                seen["torch_rng"] = torch.get_rng_state().clone()
                seen["actor_weights"] = {k: v.clone() for k, v in weights.items()}
                seen["alpha"], seen["version"] = alpha, version
            super().load_weights(weights, version, alpha)

    class Replay(builder.CompactReplay):
        def sample(self, batch_size, rng=None, *args, **kw):
            seen.setdefault("numpy_rng", copy.deepcopy(rng.bit_generator.state))
            return super().sample(batch_size, rng, *args, **kw)

    monkeypatch.setattr(builder, "NetworkActor", Actor)
    monkeypatch.setattr(builder, "CompactReplay", Replay)
    second = train_serial(cfg, tmp_path / "run", resume=True)
    assert second.counters.episodes == 8 and second.counters.updates > first.counters.updates
    assert len(learners) == 1 and {"learner", "numpy_rng"} <= set(seen)
    assert_same_state(seen["learner"], payload["learner"], "resumed learner")
    assert_same_state(seen["actor_weights"], payload["learner"]["model"], "actor weights")
    assert seen["alpha"] == float(payload["learner"]["alpha"])
    assert seen["version"] == payload["counters"]["weights_version"]
    assert_same_state(seen["actor_rng"], payload["rng"]["actor"], "actor rng")
    assert_same_state(seen["numpy_rng"], payload["rng"]["numpy"], "sampling rng")
    assert_same_state(seen["torch_rng"], payload["rng"]["torch"], "torch rng")


@pytest.mark.parametrize("kind", ["ms_sdrgn", "maac"])
def test_an_interrupted_and_resumed_run_ends_as_an_uninterrupted_one(tmp_path, kind):
    """Stopped after 4 of 8 episodes and resumed, a run ends with the learner, RNG states and
    evaluations of the same run done in one go (the trainer is deterministic for a seed).

    The replay is checkpointed and restored (its capacity, 200 steps, holds every episode: the
    resumed run samples from the stopped run's episodes). MAAC also samples with torch's RNG."""
    cfg = quick_cfg(f"model.kind={kind}", "learning.target_update_interval=3",
                    "replay.capacity=200", episodes=8)
    whole = train_serial(cfg, tmp_path / "whole")

    def stop(row):
        if row["episode"] == 4:
            raise KeyboardInterrupt

    part = train_serial(cfg, tmp_path / "parts", on_progress=stop)
    assert part.interrupted and part.counters.episodes == 4 and part.counters.updates > 0
    stored = ckpt.load_checkpoint(tmp_path / "parts" / "checkpoints" / "latest.pt")[1]["replay"]
    assert len(stored["replay"]["rows"]["slot"]) == 4 * cfg.env.episode_length
    resumed = train_serial(cfg, tmp_path / "parts", resume=True)
    assert resumed.counters == whole.counters and resumed.final == whole.final
    a = ckpt.load_checkpoint(tmp_path / "whole" / "checkpoints" / "latest.pt")[1]
    b = ckpt.load_checkpoint(tmp_path / "parts" / "checkpoints" / "latest.pt")[1]
    assert_same_state(b["learner"], a["learner"], "learner")
    assert_same_state(b["rng"], a["rng"], "rng")

    def evaluations(run):
        rows = [json.loads(x) for x in (run / "evaluations.jsonl").read_text().splitlines()]
        return [{k: v for k, v in r.items() if k != "time"} for r in rows]

    assert evaluations(tmp_path / "parts") == evaluations(tmp_path / "whole")


@pytest.mark.parametrize("spi", [0.5, 1.6, 4.0])
def test_serial_trainer_obeys_the_replay_ratio(tmp_path, spi):
    """replay.samples_per_insert is the one replay-ratio knob: the serial trainer samples that many
    transitions per stored env step, counted by the rate limiter a replay shard uses."""
    cfg = quick_cfg(f"replay.samples_per_insert={spi}", episodes=16)
    result = train_serial(cfg, tmp_path / "run")
    c = result.counters
    sampled = c.updates * cfg.learning.batch_size
    B, min_size = cfg.learning.batch_size, cfg.replay.min_size      # min_size 20: one acting batch
    assert sampled / c.env_steps == pytest.approx(spi, abs=(min_size * spi + B) / c.env_steps)
    # credit = (inserted − min_size)·spi + one batch of slack − sampled, as in a replay shard
    assert c.updates == int(((c.env_steps - min_size) * spi + B) // B)


def test_a_run_stopped_by_sigterm_at_a_random_moment_resumes_to_bit_identical_weights(tmp_path):
    """Exact resume: `sagmcs train --serial` (one thread) stopped by SIGTERM at a random moment
    (drawn from the test seed, anywhere from acting to checkpointing) and resumed ends with the
    very weights, optimiser state and RNG streams of the same run left alone."""
    import random
    import signal
    import subprocess
    import sys
    import time

    args = ["-m", "sagmcs", "train", "--serial", "--preset", "tiny", "--json", "--episodes", "60"]
    for item in QUICK + ["learning.target_update_interval=3", "learning.lr_final_fraction=0.2"]:
        args += ["--set", item]
    env = {**__import__("os").environ, "OMP_NUM_THREADS": "1"}

    def train(run, *extra):
        return subprocess.Popen([sys.executable, *args, "--run-dir", str(run), *extra], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    whole = train(tmp_path / "whole")
    assert whole.wait(timeout=300) == 0, whole.stderr.read()[-2000:]
    # the moment by progress, not by the clock (a fast machine ends the run within seconds):
    # after the k-th of the whole run's rows, k leaving at least three rows to go, and a little
    # more, so that the signal finds it acting, learning, evaluating or checkpointing
    total = len((tmp_path / "whole" / "training.jsonl").read_text().splitlines())
    assert total >= 4, total
    k = random.randint(1, total - 3)
    parts = train(tmp_path / "parts")
    rows = tmp_path / "parts" / "training.jsonl"

    def written() -> int:
        return len(rows.read_text().splitlines()) if rows.is_file() else 0

    deadline = time.monotonic() + 240
    while written() < k and time.monotonic() < deadline and parts.poll() is None:
        time.sleep(0.005)
    time.sleep(random.uniform(0.0, 0.1))
    parts.send_signal(signal.SIGTERM)
    out, err = parts.communicate(timeout=240)
    assert parts.returncode == 128 + signal.SIGTERM, (
        f"the run ended before the stop (status {parts.returncode}): {err[-500:]}")
    stopped_at = torch.load(tmp_path / "parts" / "checkpoints" / "latest.pt",
                            weights_only=True)["counters"]["episodes"]
    assert 0 < stopped_at < 60
    resumed = train(tmp_path / "parts", "--resume")
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read()[-2000:]
    a = ckpt.load_checkpoint(tmp_path / "whole" / "checkpoints" / "latest.pt")[1]
    b = ckpt.load_checkpoint(tmp_path / "parts" / "checkpoints" / "latest.pt")[1]
    assert a["counters"] == b["counters"]
    assert_same_state(b["learner"], a["learner"], f"learner (stopped at episode {stopped_at})")
    assert_same_state(b["rng"], a["rng"], "rng")
    assert_same_state(b["replay"], a["replay"], "replay")


def test_a_stop_signal_is_held_to_the_end_of_the_block_and_then_delivered():
    """stop_deferred: a SIGTERM inside the block reaches the handler installed before only when
    the block is done (the handlers are put back first); outside it, at once."""
    import signal

    from sagmcs.train.loop import stop_deferred
    got = []

    def handler(signum, frame):
        got.append(signum)
        raise KeyboardInterrupt

    before = signal.signal(signal.SIGTERM, handler)
    try:
        done = []
        with pytest.raises(KeyboardInterrupt):
            with stop_deferred():
                signal.raise_signal(signal.SIGTERM)
                done.append("the rest of the block ran")
                assert not got
        assert done and got == [signal.SIGTERM]
        assert signal.getsignal(signal.SIGTERM) is handler
        with stop_deferred():
            pass                               # no signal: nothing delivered
        assert got == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, before)


def test_a_held_stop_reaches_the_handler_where_the_thread_blocks_the_signal():
    """A Ray worker's main thread blocks SIGINT (Ray cancels a task with ``interrupt_main``):
    the Ctrl-C held by stop_deferred must still reach the KeyboardInterrupt handler, not stay
    pending behind the mask."""
    import signal

    from sagmcs.train.loop import stop_deferred
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        done = []
        with pytest.raises(KeyboardInterrupt):
            with stop_deferred():
                signal.raise_signal(signal.SIGINT)          # stays pending: the thread blocks it
                import _thread
                _thread.interrupt_main()                    # how Ray's cancel arrives
                done.append("the rest of the block ran")
        assert done
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)        # the pending one goes nowhere
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        signal.signal(signal.SIGINT, before)
