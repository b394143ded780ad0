"""``sagmcs export --format onnx``, ``.onnx`` files in ``evaluate``/``compare``/``render`` and
``sagmcs bench onboard``, as a user runs them."""

import json
import subprocess
import sys

import pytest

from cli_helpers import run  # tests/cli is on sys.path (pytest rootdir-less import)
from tests.deploy.deploy_helpers import PRETRAINED, require_deploy_extra, tiny_policy

# end-to-end: every test runs `python -m sagmcs …` as a user would (seconds each)
pytestmark = pytest.mark.slow

SMALL = PRETRAINED / "small-ms-sdrgn.pt"


@pytest.fixture(scope="module")
def small_onnx(tmp_path_factory):
    require_deploy_extra()
    out = tmp_path_factory.mktemp("deploy") / "small.onnx"
    proc = run("export", "--format", "onnx", "--checkpoint", str(SMALL), "--out", str(out))
    assert "policy written to" in proc.stdout and out.stat().st_size > 1e6
    return out


def _metrics(out: dict) -> dict:
    return {p["policy"]: {k: m["mean"] for k, m in p["metrics"].items()} for p in out["policies"]}


def test_compare_gives_the_torch_file_and_its_onnx_file_the_same_results(small_onnx):
    out = json.loads(run("compare", "--checkpoint", str(SMALL), "--checkpoint", str(small_onnx),
                         "--episodes", "16", "--seed", "2026", "--json").stdout)
    metrics = _metrics(out)
    assert list(metrics) == ["small-ms-sdrgn", "small.onnx"]
    torch_run, onnx_run = metrics.values()
    for name in ("cfe", "reward"):
        assert onnx_run[name] == pytest.approx(torch_run[name], rel=0.01), name
    assert torch_run["cfe"] > 0.1          # a trained policy's worlds, not an idle swarm


def test_evaluate_and_render_an_onnx_file_on_a_larger_swarm(small_onnx, tmp_path):
    """small was trained and exported with 6 UAVs; the file flies 10 as the torch file does."""
    args = ("--episodes", "2", "--seed", "5", "--set", "env.num_uavs=10", "--json")
    rows = [json.loads(run("evaluate", "--checkpoint", str(p), *args).stdout)["rows"][0]
            for p in (SMALL, small_onnx)]
    for name in ("cfe", "reward", "coverage"):
        assert rows[1]["metrics"][name]["mean"] == pytest.approx(rows[0]["metrics"][name]["mean"],
                                                                 rel=0.01)
    run("render", "--checkpoint", str(small_onnx), "--seed", "3", "--out", str(tmp_path / "e.gif"))
    assert (tmp_path / "e.gif").stat().st_size > 0


def test_the_action_shield_acts_the_same_on_an_onnx_file(small_onnx):
    """--shield on: the shield works on the observations outside the network, so the torch file
    and its ONNX export fly alike with it, and the shielded policy collides less."""
    args = ("--episodes", "4", "--seed", "9", "--json")
    rows = {(p.suffix, shield): json.loads(run("evaluate", "--checkpoint", str(p), "--shield", shield,
                                               *args).stdout)
            for p in (SMALL, small_onnx) for shield in ("on", "off")}
    on, onnx_on, off = rows[".pt", "on"], rows[".onnx", "on"], rows[".pt", "off"]
    assert on["policy"].endswith("+shield") and not off["policy"].endswith("+shield")
    metric = lambda out, name: out["rows"][0]["metrics"][name]["mean"]  # noqa: E731
    for name in ("cfe", "reward", "collisions"):
        assert metric(onnx_on, name) == pytest.approx(metric(on, name), rel=0.01, abs=1e-3)
    assert metric(on, "collisions") < metric(off, "collisions")


def _without(module: str, *argv: str) -> subprocess.CompletedProcess:
    """``sagmcs ARGV`` in a Python where ``module`` cannot be imported (as if not installed)."""
    code = (f"import sys; sys.modules[{module!r}] = None\n"
            "from services.cli import main; sys.exit(main(sys.argv[1:]))")
    return subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                          timeout=300)


def test_bad_input_is_one_line_with_status_2_and_writes_nothing(small_onnx, tmp_path):
    (tmp_path / "text.onnx").write_text("not a model\n")
    out = tmp_path / "out.onnx"
    cases = [
        (["export", "--format", "xyz", "--checkpoint", str(SMALL), "--out", str(out)],
         "invalid choice: 'xyz'", None),
        (["evaluate", "--checkpoint", str(tmp_path / "text.onnx"), "--episodes", "1"],
         "is not a valid ONNX model", None),
        (["compare", "--checkpoint", str(tmp_path / "text.onnx"), "--episodes", "1"],
         "is not a valid ONNX model", None),
        (["export", "--format", "onnx", "--checkpoint", str(small_onnx), "--out", str(out)],
         "is an ONNX file", None),
        (["evaluate", "--checkpoint", str(small_onnx), "--episodes", "1"],
         "needs onnxruntime, which is not installed", "onnxruntime"),
        (["export", "--format", "onnx", "--checkpoint", str(SMALL), "--out", str(out)],
         "needs onnxscript, which is not installed", "onnxscript"),
    ]
    for argv, message, missing in cases:
        proc = run(*argv, rc=2) if missing is None else _without(missing, *argv)
        assert proc.returncode == 2, (argv, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (argv, proc.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["text.onnx"]   # no output, no temp file


def test_bench_onboard_json(tmp_path):
    require_deploy_extra()
    _, _, path = tiny_policy(tmp_path / "tiny.pt")
    report = json.loads(run("bench", "onboard", "--checkpoint", str(path), "--repeats", "5",
                            "--warmup", "1", "--json").stdout)
    assert report["model"] == "ms_sdrgn" and report["threads"] == 1 and report["repeats"] == 5
    assert {"cpu", "cpu_flags", "cpu_capability", "commit", "onnxruntime", "torch"} <= set(report)
    assert report["onnx_mb"] > 0 and report["torch_weights_mb"] > 0
    assert [(c["call"], c["num_envs"], c["num_uavs"]) for c in report["calls"]] == [
        ("1 UAV", 1, 1), ("swarm", 1, 4)]
    for call in report["calls"]:
        for runtime in ("torch", "onnx"):
            p50, p99 = call[f"{runtime}_p50_ms"], call[f"{runtime}_p99_ms"]
            assert 0 < p50 <= p99
        assert 0 <= call["max_abs_diff"] < 1e-4 and call["speedup_p50"] > 0
