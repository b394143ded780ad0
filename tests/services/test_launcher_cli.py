"""`sagmcs train` as a user runs it, each in its own process with its own Ray: joining a cluster
started by `ray start --head` (`--address auto`), and a bug-type exception inside an actor task
(injected with SAGMCS_FAULT) stopping training with a clear error and a checkpoint."""

from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pytest

from sagmcs.train import checkpoint as ckpt
from services.commands.train import few_cores_note

pytestmark = pytest.mark.slow

QUICK = ["env.episode_length=10", "replay.min_size=20", "learning.batch_size=8",
         "eval.episodes=2", "eval.interval_updates=40", "replay.samples_per_insert=1.6"]
RAY = Path(sys.executable).with_name("ray")
#: Ray's warning when an actor with max_restarts > 0 gets object-store (e.g. actor handle)
#: constructor arguments: "Actor '…' has constructor arguments in the object store and
#: max_restarts > 0. If the arguments in the object store go out of scope or are lost, the actor
#: restart will fail. See https://github.com/ray-project/ray/issues/53727 …"
RESTART_ARGS_WARNING = "has constructor arguments in the object store and max_restarts > 0"


def _train(run: Path, *flags: str, env: dict | None = None, timeout: float = 240):
    args = [a for kv in QUICK for a in ("--set", kv)]
    return subprocess.run([sys.executable, "-m", "services.cli", "train", "--preset", "tiny", *args,
                           *flags, "--run-dir", str(run), "--json"],
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0", **(env or {})})


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _start_head(temp_dir: str, token: str) -> tuple[subprocess.Popen, int]:
    """`ray start --head --block` on a free port with Ray's auth ``token``, up to two tries: under
    a full load (the other xdist worker busy on both cores) Ray's own start-up has exited 1 once
    (AVX2 EPYC, 2026-12-22); a head that fails twice fails the test with what it printed.

    The token comes in ``RAY_AUTH_TOKEN``, as a user's does on a node without
    ``~/.ray/auth_token``: `ray start` refuses to start without one, and on a clean machine this
    test may run before any ``ray.init`` has written that file (CI, 2026-12-23)."""
    failures = []
    for _ in range(2):
        port = _free_port()
        head = subprocess.Popen([str(RAY), "start", "--head", "--block", "--port", str(port),
                                 "--temp-dir", temp_dir,
                                 "--node-ip-address", "127.0.0.1", "--num-cpus", "2",
                                 "--object-store-memory", "300000000",
                                 "--include-dashboard", "false", "--disable-usage-stats"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                start_new_session=True,
                                env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0",
                                     "RAY_AUTH_TOKEN": token})
        deadline = time.monotonic() + 60
        while not _listening(port) and time.monotonic() < deadline and head.poll() is None:
            time.sleep(0.5)
        if head.poll() is None and _listening(port):
            return head, port
        _stop_head(head)
        failures.append(f"exit {head.returncode}: {head.stderr.read()[-1500:]}")
    raise AssertionError("ray start --head did not come up:\n" + "\n".join(failures))


def _stop_head(head: subprocess.Popen) -> None:
    head.send_signal(signal.SIGTERM)          # --block drains and stops the head's processes
    try:
        head.wait(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(head.pid, signal.SIGKILL)
        head.wait(timeout=10)


@pytest.fixture(scope="module")
def joined_run(tmp_path_factory):
    """An 8-episode run trained by `sagmcs train --address auto` on a cluster that `ray start
    --head` started (then stopped): (run directory, the process, the head's port). Read-only: a
    test that changes the run copies it."""
    # its own (short: socket paths) temp dir, so that the head's address file does not make
    # later ray.init() calls on this machine try to join it
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    head, token = None, secrets.token_hex(32)
    try:
        head, port = _start_head(temp_dir, token)
        run = tmp_path_factory.mktemp("joined") / "run"
        proc = _train(run, "--address", "auto", "--episodes", "8",
                      env={"RAY_ADDRESS": f"127.0.0.1:{port}", "RAY_AUTH_TOKEN": token})
    finally:
        if head is not None:
            _stop_head(head)
        shutil.rmtree(temp_dir, ignore_errors=True)
    return run, proc, port


def test_joins_a_cluster_started_by_ray_start(joined_run):
    run, proc, port = joined_run
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"127.0.0.1:{port}" in proc.stderr          # it joined that cluster
    assert "Started a local Ray instance" not in proc.stderr
    # no actor handles among restartable actors' constructor arguments: Ray warns of them
    # (ray-project/ray#53727) because such an actor cannot be restarted once they are gone
    assert RESTART_ARGS_WARNING not in proc.stderr, proc.stderr[-2000:]
    out = json.loads(proc.stdout)
    assert out["counters"]["episodes"] >= 8 and out["counters"]["updates"] > 0
    assert (run / "checkpoints" / "latest.pt").is_file()


@pytest.mark.parametrize("fault, component, kept", [
    ("rollout:3", "rollout-", "final checkpoint written"),
    ("learner:4", "learner", "the last periodic checkpoint is kept"),
    ("shard:3", "shard-", "final checkpoint written"),   # its 3rd stats poll holding steps
    ("evaluator:1", "evaluator", "final checkpoint written"),
])
def test_a_bug_in_an_actor_task_stops_training_cleanly(tmp_path, fault, component, kept,
                                                      request):
    run = tmp_path / "run"
    flags = ["--episodes", "100000"]
    if fault.startswith("learner"):
        # a resumable run: the learner's periodic checkpoint exists before the fault
        first, first_proc, _ = request.getfixturevalue("joined_run")
        assert first_proc.returncode == 0, first_proc.stderr[-2000:]
        shutil.copytree(first, run)
        flags.append("--resume")
    before = len((run / "training.jsonl").read_text().splitlines()) if run.exists() else 0
    proc = _train(run, *flags, env={"SAGMCS_FAULT": fault})
    assert proc.returncode == 1, proc.stderr[-2000:]
    if fault.startswith("learner"):                  # a local cluster that trained a while
        note = few_cores_note(None, os.cpu_count())  # on 1 core: once
        assert note is None or proc.stderr.count(note) == 1, proc.stderr[-2000:]
    error = [line for line in proc.stderr.splitlines() if line.startswith("sagmcs train: error:")]
    assert len(error) == 1, proc.stderr[-2000:]
    assert component in error[0] and "InjectedFault" in error[0] and kept in error[0]
    assert str(run) in error[0]
    assert proc.stdout == ""                        # no result table for a failed run
    _, payload = ckpt.load_checkpoint(run / "checkpoints" / "latest.pt")
    rows = (run / "training.jsonl").read_text().splitlines()
    if not fault.startswith("learner"):
        assert payload["counters"]["episodes"] > 0 and len(rows) > before
        assert payload["counters"]["episodes"] == json.loads(rows[-1])["episode"]
    else:
        assert payload["counters"]["episodes"] == 8      # the checkpoint from before the fault


def test_a_component_that_fails_to_start_is_one_line_and_leaves_no_run(tmp_path):
    run = tmp_path / "run"
    proc = _train(run, "--episodes", "8", env={"SAGMCS_FAULT": "evaluator-start:1"})
    assert proc.returncode == 1, proc.stderr[-2000:]
    error = [line for line in proc.stderr.splitlines() if line.startswith("sagmcs train: error:")]
    assert error == ["sagmcs train: error: evaluator failed to start: InjectedFault: injected by "
                     "SAGMCS_FAULT at call 1"], proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert not (run / "config.json").exists()   # a new run that never started: the same
    #                                             command can run again


@pytest.mark.parametrize("flags", [
    ["--duration", "nan"], ["--duration", "inf"], ["--duration", "0"], ["--duration", "-5"],
    ["--grpc-port", "-2"], ["--metrics-port", "70000"], ["--grpc-port", "65536"],
])
def test_bad_numbers_are_refused_before_the_run_dir_is_touched(tmp_path, flags):
    """Parse-time errors (no Ray started): --grpc-port -2 used to bind 65534, --metrics-port
    70000 to fail after config.json was written, so that the retry was refused."""
    run = tmp_path / "run"
    proc = _train(run, *flags, timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert f"argument {flags[0]}" in proc.stderr and "Traceback" not in proc.stderr
    assert not run.exists()


def test_resume_without_a_checkpoint_is_refused_before_ray_starts(tmp_path):
    """A resume with records but no latest.pt used to restart at zero and append to them."""
    from sagmcs.config import load_config
    from sagmcs.train.rundir import RunDir

    run = RunDir(tmp_path / "run")
    run.prepare(load_config("tiny", QUICK), resume=False)
    run.append_evaluation({"updates": 64, "cfe": {"mean": 0.5, "std": 0.0}})
    before = run.evaluations_file.read_bytes()
    proc = _train(run.path, "--resume", timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sagmcs train: error: --resume:"), proc.stderr
    assert "no checkpoint" in lines[0] and "another --run-dir" in lines[0]
    assert "Started a local Ray instance" not in proc.stderr
    assert run.evaluations_file.read_bytes() == before


def test_a_port_in_use_is_one_line_and_the_retry_is_not_refused(tmp_path):
    """A start-up failure after the run directory was prepared (here: the metrics port is taken)
    leaves no config.json behind, so the same command can be run again."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        run = tmp_path / "run"
        proc = _train(run, "--episodes", "8", "--num-actors", "1", "--num-shards", "1",
                      "--metrics-port", str(port))
    assert proc.returncode == 2, proc.stderr[-2000:]
    error = [line for line in proc.stderr.splitlines() if line.startswith("sagmcs train: error:")]
    assert len(error) == 1 and f"cannot bind 127.0.0.1:{port}" in error[0], proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert not (run / "config.json").exists()
    assert "serial trainer" not in proc.stderr             # no hint for a run that never started


def test_the_few_cores_note_is_for_local_clusters_on_small_machines():
    assert "--serial" in few_cores_note(None, 1) and "on 1 CPU " in few_cores_note(None, 1)
    # from 2 CPUs the learner gets a core of its own and the service outruns the serial trainer
    assert few_cores_note(None, 2) is None and few_cores_note(None, None) is None
    assert few_cores_note("127.0.0.1:6379", 1) is None         # a cluster: its size is unknown
