"""The ``sagmcs`` console script routes ``query`` to the gRPC client and the rest to sagmcs.cli."""

import subprocess
import sys


def run(*args):
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True,
                          text=True, timeout=120)


def test_query_goes_to_grpc_client():
    proc = run("query", "--help")
    assert proc.returncode == 0 and "status" in proc.stdout and "watch" in proc.stdout


def test_other_commands_go_to_sagmcs_cli():
    proc = run("config", "show", "--preset", "tiny")
    assert proc.returncode == 0 and '"preset": "tiny"' in proc.stdout
    bad = run("env", "rollout", "--preset", "nope")
    assert bad.returncode == 2 and "nope" in bad.stderr


def test_unreachable_target_is_one_line_exit_1():
    proc = run("query", "status", "--target", "127.0.0.1:9", "--timeout", "1")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
