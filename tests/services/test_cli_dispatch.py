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


def test_one_parser_tree_for_every_command():
    """`sagmcs` has one parser tree: the service commands sit beside the simulator's, and
    `train` without --serial is the distributed trainer's (its flags are in the same parser)."""
    from services.cli import build_parser
    from services.commands.flags import CONFIG_PORT
    parser = build_parser()
    args = parser.parse_args(["train", "--preset", "tiny", "--num-actors", "2", "--grpc-port",
                              "--metrics-port", "0"])
    assert args.num_actors == 2 and args.grpc_port == CONFIG_PORT and args.metrics_port == 0
    assert parser.parse_args(["query", "status", "--target", "h:1"]).query_command == "status"
    assert parser.parse_args(["serve", "--run-dir", "r"]).grpc_port == 50051
    assert parser.parse_args(["bench", "system", "--actors", "1"]).actors == [1]
    assert parser.parse_args(["experiment", "run", "table1"]).seeds == 2


def test_serial_training_refuses_distributed_flags():
    proc = run("train", "--serial", "--preset", "tiny", "--num-actors", "2")
    assert proc.returncode == 2 and "--num-actors" in proc.stderr and "--serial" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_python_m_sagmcs_is_the_console_script():
    """`python -m sagmcs` runs the same tree: the service commands are there too."""
    proc = subprocess.run([sys.executable, "-m", "sagmcs", "query", "--help"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "watch" in proc.stdout


def test_simulator_commands_do_not_import_ray_or_grpc():
    code = ("import sys; from services.cli import main; main(['config', 'show', '--preset', "
            "'tiny']); print('ray' in sys.modules, 'grpc' in sys.modules, file=sys.stderr)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stderr.strip().endswith("False False"), proc.stderr
