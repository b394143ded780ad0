"""``sagmcs train --serial``, ``evaluate`` and ``render`` as a user runs them."""

import json
import subprocess
import sys

import pytest
from PIL import Image

QUICK = ["--set", "env.episode_length=10", "--set", "replay.min_size=20", "--set",
         "learning.batch_size=8", "--set", "eval.episodes=2", "--set", "eval.interval_updates=8"]


def run(*args, rc=0):
    proc = subprocess.run([sys.executable, "-m", "sagmcs", *args], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == rc, proc.stderr[-2000:]
    return proc


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("cli") / "run"
    proc = run("train", "--serial", "--preset", "tiny", "--episodes", "4", "--run-dir", str(run_dir),
               *QUICK)
    return run_dir, proc


def test_train_prints_final_table(trained):
    run_dir, proc = trained
    assert "final evaluation" in proc.stdout and "greedy" in proc.stdout and "random" in proc.stdout
    assert (run_dir / "checkpoints" / "latest.pt").is_file()


def test_train_resume_json(trained):
    run_dir, _ = trained
    out = json.loads(run("train", "--serial", "--preset", "tiny", "--episodes", "6", "--run-dir",
                         str(run_dir), "--resume", "--json", *QUICK).stdout)
    assert out["counters"]["episodes"] == 6 and out["final"]["cfe"]["mean"] >= 0


def test_evaluate_rows_per_dropout(trained):
    run_dir, _ = trained
    out = json.loads(run("evaluate", "--checkpoint", str(run_dir), "--episodes", "2",
                         "--dropout", "0,0.5,1", "--json").stdout)
    assert [r["comm_dropout"] for r in out["rows"]] == [0.0, 0.5, 1.0]
    assert set(out["rows"][0]["metrics"]) == {"reward", "cfe", "coverage", "fairness", "energy"}


def test_evaluate_reference_policy_table():
    proc = run("evaluate", "--policy", "greedy", "--preset", "tiny", "--episodes", "2")
    assert "greedy" in proc.stdout and "cfe" in proc.stdout


def test_render_checkpoint(trained, tmp_path):
    run_dir, _ = trained
    out = tmp_path / "ep.gif"
    run("render", "--checkpoint", str(run_dir / "checkpoints" / "latest.pt"), "--out", str(out))
    with Image.open(out) as im:
        assert im.n_frames == 11


@pytest.mark.parametrize("args,needle", [
    (("evaluate", "--checkpoint", "/nonexistent/ckpt.pt"), "no such file"),
    (("evaluate",), "--checkpoint"),
    (("evaluate", "--policy", "random", "--preset", "tiny", "--dropout", "0,2"), "--dropout"),
    (("train", "--preset", "tiny"), "--serial"),   # python -m sagmcs has no Ray layer
    (("train", "--serial", "--preset", "tiny", "--set", "learning.gamma=3"), "learning.gamma"),
])
def test_bad_input_exits_2(args, needle):
    proc = run(*args, rc=2)
    assert needle in proc.stderr and "Traceback" not in proc.stderr


def test_truncated_checkpoint_and_other_model_refused(trained, tmp_path):
    run_dir, _ = trained
    ckpt = run_dir / "checkpoints" / "latest.pt"
    bad = tmp_path / "bad.pt"
    bad.write_bytes(ckpt.read_bytes()[:1000])
    proc = run("evaluate", "--checkpoint", str(bad), rc=2)
    assert "truncated or corrupt" in proc.stderr and proc.stderr.count("\n") == 1
    proc = run("evaluate", "--checkpoint", str(ckpt), "--preset", "small", rc=2)
    assert "different model" in proc.stderr


def test_existing_run_dir_is_not_clobbered(trained):
    run_dir, _ = trained
    before = (run_dir / "config.json").read_text()
    proc = run("train", "--serial", "--preset", "tiny", "--run-dir", str(run_dir), *QUICK, rc=2)
    assert "already holds a run" in proc.stderr
    assert (run_dir / "config.json").read_text() == before
