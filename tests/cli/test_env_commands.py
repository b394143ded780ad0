"""CLI smoke tests, run as a user would: ``python -m sagmcs …`` in a subprocess."""

import json
import subprocess
import sys

import pytest
from PIL import Image

# end-to-end: every test runs `python -m sagmcs …` as a user would (seconds each)
pytestmark = pytest.mark.slow


def run(*args, check_rc=0):
    proc = subprocess.run([sys.executable, "-m", "sagmcs", *args], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == check_rc, proc.stderr
    return proc


def test_rollout_json_reports_every_metric():
    out = json.loads(run("env", "rollout", "--preset", "tiny", "--policy", "greedy",
                         "--episodes", "3", "--json").stdout)
    assert out["policy"] == "greedy" and out["episodes"] == 3
    for name in ("reward", "cfe", "coverage", "fairness", "energy"):
        assert set(out["metrics"][name]) == {"mean", "std"}
    assert 0 < out["metrics"]["energy"]["mean"] < 2


def test_rollout_table_and_gif(tmp_path):
    gif = tmp_path / "sub" / "ep.gif"
    proc = run("env", "rollout", "--preset", "tiny", "--policy", "random", "--episodes", "2",
               "--dropout", "0.2", "--render", str(gif))
    assert "cfe" in proc.stdout and "random" in proc.stdout and "dropout 0.2" in proc.stdout
    with Image.open(gif) as im:
        assert im.n_frames == 41  # reset frame + T = 40 steps of the tiny preset


def test_same_seed_same_numbers():
    args = ("env", "rollout", "--preset", "tiny", "--policy", "random", "--episodes", "2",
            "--seed", "7", "--json")
    assert json.loads(run(*args).stdout)["metrics"] == json.loads(run(*args).stdout)["metrics"]


@pytest.mark.parametrize("args,needle", [
    (("env", "rollout", "--preset", "tiny", "--set", "env.comm_dropout=3"), "env.comm_dropout"),
    (("env", "rollout", "--preset", "tiny", "--dropout", "1.5"), "env.comm_dropout"),
    (("env", "rollout", "--preset", "nope"), "nope"),
    (("env", "rollout", "--preset", "tiny", "--set", "env.coverage_radius=100"), "R_cov"),
    (("env", "rollout", "--preset", "tiny", "--set", "env.unknown=1"), "env.unknown"),
    (("env", "rollout", "--preset", "tiny", "--episodes", "0"), "episodes"),
    (("env", "rollout", "--preset", "tiny", "--policy", "smart"), "policy"),
    (("bench", "env", "--preset", "tiny", "--num-envs", "0"), "num-envs"),
])
def test_bad_input_exits_2_with_one_line(args, needle):
    proc = run(*args, check_rc=2)
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("sagmcs") and "error" in ln]
    assert len(lines) == 1


def test_bad_config_file_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("env: [1, 2\n")
    proc = run("env", "rollout", "--config", str(bad), check_rc=2)
    assert "cannot parse" in proc.stderr and "Traceback" not in proc.stderr


def test_bench_env_json_keys():
    out = json.loads(run("bench", "env", "--preset", "tiny", "--num-envs", "2,4",
                         "--episodes", "1", "--json").stdout)
    assert out["env_steps_per_s"] > 0 and out["agent_steps_per_s"] == pytest.approx(
        out["env_steps_per_s"] * 4)
    assert [r["num_envs"] for r in out["runs"]] == [2, 4]


def test_config_show_prints_resolved_tree():
    out = json.loads(run("config", "show", "--preset", "small", "--set", "env.num_uavs=7").stdout)
    assert out["env"]["num_uavs"] == 7 and out["preset"] == "small" and len(out["config_hash"]) == 16


def test_console_script_installed():
    import shutil
    exe = shutil.which("sagmcs") or str(__import__("pathlib").Path(sys.executable).with_name("sagmcs"))
    proc = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "env" in proc.stdout and "bench" in proc.stdout


def test_bench_env_table_has_a_row_per_env_count():
    out = run("bench", "env", "--preset", "tiny", "--num-envs", "2,4", "--episodes", "1").stdout
    assert "env benchmark, preset tiny" in out and "agent steps/s" in out
    rows = [line for line in out.splitlines() if line.startswith("│")]
    assert [row.split("│")[1].strip() for row in rows] == ["2", "4"]
