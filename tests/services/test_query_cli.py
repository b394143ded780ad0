"""``python -m services.commands.query``: the client in a subprocess against a real server on 127.0.0.1."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from sagmcs.train.rundir import RunDir, read_jsonl
from services.api.grpc_server import DIAGNOSTIC_NAMES, METRIC_NAMES, RunDirSource, serve

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
ENV.pop("SAGMCS_TOKEN", None)


def query(*argv, timeout=60):
    return subprocess.run([sys.executable, "-m", "services.commands.query", *map(str, argv)], cwd=ROOT,
                          env=ENV, capture_output=True, text=True, timeout=timeout)


def one_line_error(proc, status: int, *words: str) -> str:
    assert proc.returncode == status, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sagmcs query: error: "), proc.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def server(trained_run):
    token = "cli-token"
    srv, port = serve(RunDirSource(trained_run[0]), poll_interval=0.05)
    guarded, guarded_port = serve(RunDirSource(trained_run[0]), token=token)
    yield f"127.0.0.1:{port}", f"127.0.0.1:{guarded_port}", token
    srv.stop(None).wait(5)
    guarded.stop(None).wait(5)


def test_status_and_latest_json(server, trained_run):
    target = server[0]
    path, result = trained_run
    proc = query("status", "--target", target, "--json")
    assert proc.returncode == 0, proc.stderr
    status = json.loads(proc.stdout)
    assert status["counters"] == {"env_steps": result.counters.env_steps,
                                  "episodes": result.counters.episodes,
                                  "updates": result.counters.updates,
                                  "weights_version": result.counters.weights_version,
                                  "evaluations": result.counters.evaluations}
    assert status["components"][0]["name"] == "api" and status["components"][0]["pid"] > 0

    proc = query("latest", "--target", target, "--json")
    assert proc.returncode == 0, proc.stderr
    latest, expected = json.loads(proc.stdout), read_jsonl(path / "evaluations.jsonl")[-1]
    for key in ("step", "episode", "updates", "weights_version", *METRIC_NAMES,
                *DIAGNOSTIC_NAMES):
        assert latest[key] == expected[key], key


def test_history_json_with_filters(server, trained_run):
    rows = read_jsonl(trained_run[0] / "evaluations.jsonl")
    proc = query("history", "--target", server[0], "--json")
    assert proc.returncode == 0, proc.stderr
    history = json.loads(proc.stdout)
    assert history["total"] == len(rows)
    assert [e["updates"] for e in history["evaluations"]] == [r["updates"] for r in rows]
    proc = query("history", "--target", server[0], "--json", "--limit", 1)
    assert [e["index"] for e in json.loads(proc.stdout)["evaluations"]] == [len(rows) - 1]
    proc = query("history", "--target", server[0], "--json", "--since-updates", rows[-1]["updates"])
    assert [e["updates"] for e in json.loads(proc.stdout)["evaluations"]] == [rows[-1]["updates"]]


def test_watch_json_count(server):
    proc = query("watch", "--target", server[0], "--json", "--include-latest", "--count", 1)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["index"] >= 1
    assert proc.stderr.startswith(f"watching {server[0]} for the latest and new evaluations")


def test_evaluate_json(server, trained_run):
    proc = query("evaluate", "--target", server[0], "--json", "--episodes", 2, "--seed", 3,
                 "--dropout", 0.25)
    assert proc.returncode == 0, proc.stderr
    answer = json.loads(proc.stdout)
    assert (answer["episodes"], answer["seed"], answer["comm_dropout"]) == (2, 3, 0.25)
    assert answer["weights_version"] == trained_run[1].counters.weights_version
    assert set(answer["cfe"]) == {"mean", "std"}
    for name in DIAGNOSTIC_NAMES:
        assert set(answer[name]) == {"mean", "std"}, name


def test_tables(server):
    for argv, words in ((["status"], ["training status", "env steps", "api", "answers these queries"]),
                        (["latest"], ["latest evaluation", "cfe", "behaviour diagnostics",
                                      "drained", "station visits", "collisions"]),
                        (["history"], ["evaluations (", "coverage", "behaviour diagnostics",
                                       "drained"]),
                        (["evaluate", "--episodes", 1], ["evaluation of weights version", "±",
                                                         "behaviour diagnostics", "r_charge"])):
        proc = query(*argv, "--target", server[0])
        assert proc.returncode == 0, proc.stderr
        for word in words:
            assert word in proc.stdout, (argv, proc.stdout)


DIAGNOSTICS = {"drained_share": {"mean": 0.125, "std": 0.0625},
               "station_visits": {"mean": 1.5, "std": 0.5},
               "collisions": {"mean": 0.25, "std": 0.125},
               "r_self": {"mean": 0.0625, "std": 0.03125}, "r_swarm": {"mean": 0.1875, "std": 0.0},
               "r_charge": {"mean": -0.75, "std": 0.25}, "r_energy": {"mean": -0.046875, "std": 0.0},
               "shaping": {"mean": 0.015625, "std": 0.0078125}}


def test_diagnostics_of_new_and_old_records(run_copy):
    """The values an evaluation record carries come out in --json and the tables; a record from
    before the diagnostics gives zeros."""
    assert set(DIAGNOSTICS) == set(DIAGNOSTIC_NAMES)
    rows = read_jsonl(run_copy / "evaluations.jsonl")
    top = rows[-1]["updates"]
    old = {k: v for k, v in rows[-1].items() if k not in DIAGNOSTIC_NAMES}
    RunDir(run_copy).append_evaluation({**old, "updates": top + 8})
    RunDir(run_copy).append_evaluation({**rows[-1], **DIAGNOSTICS, "updates": top + 16})
    srv, port = serve(RunDirSource(run_copy), poll_interval=0.05)
    target = f"127.0.0.1:{port}"
    try:
        proc = query("history", "--target", target, "--json", "--limit", 2)
        assert proc.returncode == 0, proc.stderr
        before, after = json.loads(proc.stdout)["evaluations"]
        assert {k: after[k] for k in DIAGNOSTIC_NAMES} == DIAGNOSTICS
        assert {k: before[k] for k in DIAGNOSTIC_NAMES} == {
            k: {"mean": 0.0, "std": 0.0} for k in DIAGNOSTIC_NAMES}
        for key in METRIC_NAMES:
            assert after[key] == rows[-1][key], key

        proc = query("latest", "--target", target)
        assert proc.returncode == 0, proc.stderr
        for cell in ("12.5%", "1.50", "0.25", "+0.0625", "+0.1875", "-0.7500", "-0.0469",
                     "+0.0156"):
            assert cell in proc.stdout, (cell, proc.stdout)

        proc = query("watch", "--target", target, "--include-latest", "--count", 1)
        assert proc.returncode == 0, proc.stderr
        line = proc.stdout.strip()
        assert f"#{len(rows) + 1} updates {top + 16}" in line
        assert "drained 12.5%, station visits 1.50, collisions 0.25" in line, line
    finally:
        srv.stop(None).wait(5)


@pytest.mark.parametrize("argv, field", [
    (["--episodes", 0], "episodes"), (["--episodes", 1000], "episodes"),
    (["--episodes", 1, "--seed", -1], "seed"), (["--episodes", 1, "--dropout", 2], "comm_dropout"),
])
def test_invalid_argument_from_the_server_exits_2(server, argv, field):
    one_line_error(query("evaluate", "--target", server[0], *argv), 2, field)


def test_bad_arguments_exit_2_with_one_line(server):
    one_line_error(query("status", "--target", "no-port-here"), 2, "HOST:PORT")
    one_line_error(query("status"), 2, "--target")
    one_line_error(query("bogus", "--target", server[0]), 2, "bogus")
    one_line_error(query("evaluate", "--target", server[0], "--episodes", "many"), 2, "many")
    one_line_error(query("watch", "--target", server[0], "--count", 0), 2, "--count")
    one_line_error(query("history", "--target", server[0], "--limit", -1), 2, "limit")


@pytest.mark.parametrize("argv, flag", [
    (["history", "--limit", 99999999999], "--limit"),
    (["history", "--limit", 2**31], "--limit"),
    (["history", "--since-updates", 2**63], "--since-updates"),
    (["history", "--since-updates", -1], "--since-updates"),
    (["evaluate", "--episodes", 99999999999], "--episodes"),
    (["evaluate", "--seed", 2**64], "--seed"),
])
def test_out_of_range_numbers_exit_2_before_any_call(argv, flag):
    """Values that do not fit the request fields (int32 / int64) are refused by the parser; no
    server is needed (nothing listens on port 1)."""
    one_line_error(query(argv[0], "--target", "127.0.0.1:1", *argv[1:]), 2, flag)


def test_unreachable_server_exits_1_within_the_deadline():
    """Nothing listens: a call fails at once (UNAVAILABLE), the watch waits --timeout for a
    connection and gives up. The port is held bound (and not listening) for the whole test, so
    nothing else can take it meanwhile."""
    held = socket.socket()
    held.bind(("127.0.0.1", 0))
    target = f"127.0.0.1:{held.getsockname()[1]}"
    one_line_error(query("status", "--target", target, "--timeout", 2), 1, "cannot reach", target,
                   "(unavailable:")
    one_line_error(query("watch", "--target", target, "--timeout", 2), 1, "cannot reach", target,
                   "(no connection within 2 s)")
    held.close()


@pytest.fixture
def silent_server():
    """127.0.0.1:PORT of a socket that takes TCP connections and never answers (no HTTP/2)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen(64)
        yield f"127.0.0.1:{s.getsockname()[1]}"


@pytest.mark.parametrize("command", ["status", "latest", "history", "evaluate"])
def test_a_silent_server_ends_each_call_at_the_timeout(silent_server, command):
    """A server that never answers: the call ends with its --timeout deadline (DEADLINE_EXCEEDED,
    exit 1), not with a hang; evaluate's default deadline is 600 s, so its answer here comes from
    --timeout 1.5 (the subprocess itself is killed after 60 s)."""
    one_line_error(query(command, "--target", silent_server, "--timeout", 1.5), 1,
                   f"no answer from {silent_server} within the deadline (--timeout; "
                   "deadline_exceeded:")


def test_a_silent_server_ends_the_watch_at_the_timeout(silent_server):
    one_line_error(query("watch", "--target", silent_server, "--timeout", 1.5), 1, "cannot reach",
                   silent_server, "(no connection within 1.5 s)")


def test_token(server):
    _, guarded, token = server
    one_line_error(query("status", "--target", guarded), 1, "unauthenticated")
    one_line_error(query("status", "--target", guarded, "--token", "wrong"), 1, "unauthenticated")
    assert query("status", "--target", guarded, "--token", token, "--json").returncode == 0
    env = {**ENV, "SAGMCS_TOKEN": token}
    proc = subprocess.run([sys.executable, "-m", "services.commands.query", "latest", "--target", guarded,
                           "--json"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_the_client_does_not_import_torch():
    code = ("import sys, services.commands.query; "
            "bad = [m for m in ('torch', 'sagmcs', 'ray') if m in sys.modules]; "
            "print(bad); assert not bad")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=ENV, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
