"""``sagmcs train --serial``, ``evaluate`` and ``render`` as a user runs them."""

import json
import shutil
from pathlib import Path

import pytest
from PIL import Image

from sagmcs.env.metrics import DIAGNOSTIC_NAMES, summarize
from sagmcs.train.checkpoint import load_checkpoint
from sagmcs.train.builder import evaluate_network

from cli_helpers import QUICK, run  # tests/cli is on sys.path (pytest rootdir-less import)

from tests.deploy.deploy_helpers import PRETRAINED

SMALL = PRETRAINED / "small-ms-sdrgn.pt"

# end-to-end: every test runs `python -m sagmcs …` as a user would (seconds each)
pytestmark = pytest.mark.slow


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
    _, before = load_checkpoint(run_dir)
    out = json.loads(run("train", "--serial", "--preset", "tiny", "--episodes", "6", "--run-dir",
                         str(run_dir), "--resume", "--json", *QUICK).stdout)
    assert out["counters"]["episodes"] == 6 and out["counters"]["updates"] > before["counters"]["updates"]
    evaluations = [json.loads(x) for x in (run_dir / "evaluations.jsonl").read_text().splitlines()]
    assert evaluations[-1]["updates"] == out["counters"]["updates"]
    assert out["final"] == {k: evaluations[-1][k] for k in out["final"]}
    assert set(out["final"]) >= {"cfe", "coverage", "fairness", "energy", "reward"}
    # the resumed learner continued the checkpointed one: its own update count and Adam's step
    # count cover both legs, not only the updates made after the resume
    _, after = load_checkpoint(run_dir)
    learner = after["learner"]
    assert learner["updates"] == after["counters"]["updates"] == out["counters"]["updates"]
    steps = {float(s["step"]) for s in learner["optimizer"]["state"].values()}
    assert steps == {float(out["counters"]["updates"])}
    assert {float(s["step"]) for s in learner["alpha_optimizer"]["state"].values()} == steps


def test_evaluate_rows_per_dropout(trained):
    run_dir, _ = trained
    out = json.loads(run("evaluate", "--checkpoint", str(run_dir), "--episodes", "2",
                         "--dropout", "0,0.5,1", "--json").stdout)
    assert [r["comm_dropout"] for r in out["rows"]] == [0.0, 0.5, 1.0]
    assert out["policy"] == str(run_dir / "checkpoints" / "latest.pt")   # the file it evaluated
    assert set(out["rows"][0]["metrics"]) == {"reward", "cfe", "coverage", "fairness", "energy",
                                              *DIAGNOSTIC_NAMES}
    assert 0 <= out["rows"][0]["metrics"]["drained_share"]["mean"] <= 1
    # each row is the checkpoint's network evaluated at that dropout (the default seed 12345) …
    cfg, payload = load_checkpoint(run_dir)
    learner = payload["learner"]
    for row in out["rows"]:
        direct = summarize(evaluate_network(cfg, learner["model"], float(learner["alpha"]), 2,
                                            seed=12345, dropout=row["comm_dropout"]))
        assert row["metrics"] == direct, row["comm_dropout"]
    # … and the dropout was applied: without any link the swarm behaves differently
    assert out["rows"][0]["metrics"] != out["rows"][2]["metrics"]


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
    (("train", "--preset", "tiny", "--set", "learning.gamma=3"), "learning.gamma"),   # Ray path
    (("train", "--preset", "tiny", "--tls-cert", "c.pem"), "--tls-cert and --tls-key"),
    (("train", "--preset", "tiny", "--tls-cert", "/nonexistent", "--tls-key", "/nonexistent"),
     "--tls-cert: cannot read"),
    (("train", "--preset", "tiny", "--token", " "), "--token: must not be empty"),
    (("serve", "--run-dir", ".", "--tls-key", "k.pem"), "--tls-cert and --tls-key"),
    (("train", "--preset", "tiny", "--set", "services.bind_host=0.0.0.0", "--grpc-port", "0"),
     "without a bearer token"),
    (("serve", "--run-dir", ".", "--host", "0.0.0.0"), "without a bearer token"),
    (("train", "--serial", "--preset", "tiny", "--set", "learning.gamma=3"), "learning.gamma"),
    (("train", "--serial", "--preset", "tiny", "--set", "env.num_uavs=.inf"), "env.num_uavs"),
    (("train", "--serial", "--preset", "tiny", "--set", "env.num_uavs=.nan"), "env.num_uavs"),
    (("bench", "learner", "--preset", "tiny", "--seconds", "nan"), "--seconds"),
    (("bench", "learner", "--preset", "tiny", "--seconds", "0"), "--seconds"),
    (("bench", "learner", "--preset", "tiny", "--learners", "1,2", "--local-cnn", "dense"),
     "--local-cnn: the dense comparison times one learner"),
    (("bench", "learner", "--preset", "tiny", "--local-cnn", "sparser"), "--local-cnn"),
    (("bench", "learner", "--preset", "tiny", "--batches-from", "/nonexistent/ckpt.pt"),
     "no such file"),
    (("bench", "learner", "--preset", "tiny", "--learners", "1,2", "--batches-from", str(SMALL)),
     "--batches-from: times one learner"),
    (("train", "--serial", "--preset", "tiny", "--resume"), "--resume: give --run-dir"),
    (("train", "--preset", "tiny", "--resume"), "--resume: give --run-dir"),
    (("evaluate", "--checkpoint", str(SMALL), "--policy", "greedy"), "not both"),
    (("evaluate", "--checkpoint", str(SMALL), "--set", "model.hidden=7"),
     "--set model.hidden=7: the model is the checkpoint's"),
    (("render", "--preset", "tiny", "--out", "x.gif"), "render: give --checkpoint"),
])
def test_bad_input_exits_2(args, needle):
    proc = run(*args, rc=2)
    assert needle in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("args, needle", [
    (("train", "--help"), "Ray"), (("query", "--help"), "gRPC"), (("serve", "--help"), "--run-dir"),
    (("train", "--serial", "--help"), "--serial")])
def test_python_m_sagmcs_is_the_console_script(args, needle):
    """``python -m sagmcs`` has the service commands too: train without --serial runs on Ray."""
    assert needle in run(*args).stdout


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
    for serial in (["--serial"], []):         # the distributed one refuses it before Ray starts
        proc = run("train", *serial, "--preset", "tiny", "--run-dir", str(run_dir), *QUICK, rc=2)
        assert "already holds a run" in proc.stderr
        # exactly one line: no blank line of a progress bar that never showed before it
        assert proc.stderr.count("\n") == 1 and proc.stderr.endswith("\n"), repr(proc.stderr)
        assert (run_dir / "config.json").read_text() == before


def one_line(proc) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sagmcs: error: "), proc.stderr[-2000:]
    return lines[0]


def test_resume_without_a_checkpoint_is_refused(trained, tmp_path):
    """cp -a RUN r; rm r/checkpoints/latest.pt; train --resume: refused, the records untouched."""
    run_dir = Path(shutil.copytree(trained[0], tmp_path / "r"))
    (run_dir / "checkpoints" / "latest.pt").unlink()
    before = (run_dir / "evaluations.jsonl").read_bytes()
    proc = run("train", "--serial", "--preset", "tiny", "--episodes", "8", "--run-dir",
               str(run_dir), "--resume", *QUICK, rc=2)
    line = one_line(proc)
    assert "no checkpoint" in line and "another --run-dir" in line and str(run_dir) in line
    assert (run_dir / "evaluations.jsonl").read_bytes() == before


def test_a_run_dir_under_a_regular_file_is_one_line(tmp_path):
    blocker = tmp_path / "passwd"
    blocker.write_text("root:x:0:0\n")
    proc = run("train", "--serial", "--preset", "tiny", "--run-dir", str(blocker / "x"), *QUICK,
               rc=2)
    assert str(blocker / "x") in one_line(proc)
    assert blocker.read_text() == "root:x:0:0\n"


@pytest.mark.parametrize("serial", [True, False])
def test_bf16_on_a_cpu_without_it_is_refused_before_the_run_dir_is_made(tmp_path, monkeypatch,
                                                                        capsys, serial):
    """The capability probe of an AVX2-only CPU: an explicit bf16 is one line and exit 2, no run
    directory and no Ray cluster; auto trains in fp32 there (test_learner.py)."""
    import torch
    from services.cli import main
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    run_dir = tmp_path / "run"
    args = ["train", "--preset", "tiny", "--run-dir", str(run_dir), "--set",
            "learning.precision=bf16"] + (["--serial"] if serial else [])
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("sagmcs") and err.count("\n") == 1
    assert "error: learning.precision=bf16: this CPU" in err
    assert not run_dir.exists()


def test_an_os_error_while_training_is_one_line(monkeypatch, capsys):
    """A full disk mid-run (here: on the first checkpoint) ends with one line and status 1."""
    import sagmcs.train.serial
    from sagmcs.cli import main

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(sagmcs.train.serial, "train_serial", disk_full)
    assert main(["train", "--serial", "--preset", "tiny", "--json"]) == 1
    assert capsys.readouterr().err == "sagmcs: error: [Errno 28] No space left on device\n"


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP"])
def test_stop_signal_writes_the_final_checkpoint(tmp_path, signame):
    """SIGTERM/SIGHUP take Ctrl-C's path: the final checkpoint holds every finished batch (at
    most the one batch whose record was not yet written more), one line, exit 128 + signal."""
    import signal
    import subprocess
    import sys
    import time

    import torch
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "sagmcs", "train", "--serial", "--preset", "tiny",
                             "--episodes", "100000", "--run-dir", str(run_dir), *QUICK],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rows = run_dir / "training.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if rows.is_file() and len(rows.read_text().splitlines()) >= 6:
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.stderr.read()
    proc.send_signal(getattr(signal, signame))
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == 128 + getattr(signal, signame), err[-2000:]
    assert "interrupted: final checkpoint written" in out
    last = json.loads(rows.read_text().splitlines()[-1])
    saved = torch.load(run_dir / "checkpoints" / "latest.pt", weights_only=True)["counters"]
    batch = 2                                   # tiny: services.envs_per_actor episodes a batch
    assert last["episode"] <= saved["episodes"] <= last["episode"] + batch
    assert saved["updates"] >= last["updates"] > 0
