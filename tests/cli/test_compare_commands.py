"""``sagmcs compare`` and ``sagmcs export`` as a user runs them."""

import json

import pytest
import torch

from cli_helpers import QUICK, run  # tests/cli is on sys.path (pytest rootdir-less import)

# end-to-end: every test runs `python -m sagmcs …` as a user would (seconds each)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("compare") / "run"
    run("train", "--serial", "--preset", "tiny", "--episodes", "4", "--run-dir", str(path), *QUICK)
    return path


def test_compare_json_same_worlds_and_statistics(run_dir):
    out = json.loads(run("compare", "--checkpoint", str(run_dir), "--policy", "greedy", "--policy",
                         "random", "--episodes", "6", "--seed", "40", "--json").stdout)
    assert out["episodes"] == 6 and out["seed"] == 40
    labels = [row["policy"] for row in out["policies"]]
    assert labels == ["run", "greedy", "random"]
    cfe = {row["policy"]: row["metrics"]["cfe"] for row in out["policies"]}
    assert all(m["n"] == 6 for m in cfe.values())
    assert cfe["run"]["p_vs_first"] is None and 0 <= cfe["greedy"]["p_vs_first"] <= 1
    assert cfe["random"]["p_vs_greedy"] is not None
    lo, hi = cfe["greedy"]["ci95"]
    assert lo < cfe["greedy"]["mean"] < hi
    # greedy on its own on the same seeds gives the same numbers: the worlds are shared
    alone = json.loads(run("compare", "--preset", "tiny", "--policy", "greedy", "--episodes", "6",
                           "--seed", "40", "--json", *QUICK[:2]).stdout)
    assert alone["policies"][0]["metrics"]["cfe"]["mean"] == pytest.approx(cfe["greedy"]["mean"])
    assert "drained_share" in out["policies"][0]["metrics"]


def test_compare_takes_a_list_of_dropouts_a_table_each_on_the_same_worlds(run_dir):
    args = ("compare", "--checkpoint", str(run_dir), "--policy", "greedy", "--episodes", "4",
            "--seed", "40")
    out = json.loads(run(*args, "--dropout", "0,1", "--json").stdout)
    assert "policies" not in out and [c["comm_dropout"] for c in out["comparisons"]] == [0.0, 1.0]
    for comparison in out["comparisons"]:
        assert [r["policy"] for r in comparison["policies"]] == ["run", "greedy"]
        assert comparison["policies"][1]["metrics"]["cfe"]["p_vs_first"] is not None
    alone = json.loads(run(*args, "--dropout", "1", "--json").stdout)
    assert alone["comm_dropout"] == 1.0 and alone["policies"] == out["comparisons"][1]["policies"]
    table = run(*args, "--dropout", "0,1").stdout
    assert "comm dropout 0" in table and "comm dropout 1" in table
    assert table.count("held-out episodes") == 2 and table.count("Welch") == 1


def test_compare_shield_evaluates_each_checkpoint_with_and_without_its_action_shield(run_dir):
    out = json.loads(run("compare", "--checkpoint", str(run_dir), "--shield", "both",
                         "--episodes", "6", "--seed", "40", "--json").stdout)
    rows = {row["policy"]: row["metrics"] for row in out["policies"]}
    assert list(rows) == ["run", "run +shield"]
    assert rows["run +shield"]["collisions"]["mean"] <= rows["run"]["collisions"]["mean"]
    assert rows["run +shield"]["collisions"]["mean"] < 0.05
    on = json.loads(run("compare", "--checkpoint", str(run_dir), "--shield", "on",
                        "--episodes", "6", "--seed", "40", "--json").stdout)
    assert [row["policy"] for row in on["policies"]] == ["run +shield"]
    assert on["policies"][0]["metrics"]["cfe"]["mean"] == rows["run +shield"]["cfe"]["mean"]


def test_compare_table(run_dir):
    proc = run("compare", "--checkpoint", str(run_dir / "checkpoints" / "latest.pt"), "--policy",
               "greedy", "--episodes", "3", "--seed", "7")
    assert "run/latest" in proc.stdout and "greedy" in proc.stdout and "Welch" in proc.stdout


@pytest.mark.parametrize("args, message", [
    ((), "give at least one --checkpoint"),
    (("--policy", "greedy"), "give --preset"),
    (("--preset", "tiny", "--policy", "greedy", "--seed", str(2**32 - 1)), "evaluation seeds"),
    (("--preset", "tiny", "--policy", "greedy", "--dropout", "2"), "--dropout"),
    (("--checkpoint", "/nonexistent/x.pt"), "no such file"),
])
def test_compare_bad_input_is_one_line(args, message):
    proc = run("compare", *args, rc=2)
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_export_is_weights_only_and_evaluates_like_the_checkpoint(run_dir, tmp_path):
    card = tmp_path / "card.json"
    card.write_text(json.dumps({"command": "sagmcs train …", "commit": "abc1234"}))
    out = tmp_path / "policy.pt"
    run("export", "--checkpoint", str(run_dir), "--out", str(out), "--card", str(card))
    payload = torch.load(out, weights_only=True)
    assert payload["format"] == "sagmcs-policy-v1" and payload["card"]["commit"] == "abc1234"
    assert "optimizer" not in payload and set(payload) >= {"config", "model", "alpha"}
    evals = [json.loads(run("evaluate", "--checkpoint", str(p), "--episodes", "2", "--seed", "3",
                            "--json").stdout)["rows"][0]["metrics"] for p in (run_dir, out)]
    assert evals[0] == evals[1]
    run("render", "--checkpoint", str(out), "--seed", "3", "--out", str(tmp_path / "ep.gif"))
    assert (tmp_path / "ep.gif").stat().st_size > 0


def test_export_records_the_action_shield_and_the_file_flies_with_it(run_dir, tmp_path):
    out = tmp_path / "shielded.pt"
    run("export", "--checkpoint", str(run_dir), "--out", str(out), "--shield", "on")
    assert torch.load(out, weights_only=True)["config"]["model"]["action_shield"] is True
    args = ("--episodes", "3", "--seed", "40", "--json")
    shielded = json.loads(run("evaluate", "--checkpoint", str(out), *args).stdout)
    by_flag = json.loads(run("evaluate", "--checkpoint", str(run_dir), "--shield", "on",
                             *args).stdout)
    assert shielded["policy"].endswith("+shield")
    assert shielded["rows"][0]["metrics"] == by_flag["rows"][0]["metrics"]


def test_export_refuses_a_bad_card(run_dir, tmp_path):
    (tmp_path / "card.json").write_text("[1, 2]")
    proc = run("export", "--checkpoint", str(run_dir), "--out", str(tmp_path / "p.pt"), "--card",
               str(tmp_path / "card.json"), rc=2)
    assert "JSON object" in proc.stderr and not (tmp_path / "p.pt").exists()


@pytest.mark.parametrize("flags, message", [
    (["--format", "onnx", "--out", "p.pt"], "must end in .onnx for --format onnx"),
    (["--out", "p.onnx"], "ends in .onnx; pass --format onnx"),
    (["--checkpoint", "missing", "--out", "p.pt"], "no such file or run directory"),
])
def test_export_refuses_an_output_its_suffix_would_misname(run_dir, tmp_path, flags, message):
    """Policy files are told apart by their suffix (.onnx is read by onnxruntime), so an export
    whose --out names the other kind is refused before anything is written."""
    argv = [str(tmp_path / a) if a in ("p.pt", "p.onnx", "missing") else a for a in flags]
    if "--checkpoint" not in argv:
        argv = ["--checkpoint", str(run_dir), *argv]
    proc = run("export", *argv, rc=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_export_replaces_an_existing_file_only_with_force(run_dir, tmp_path):
    out = tmp_path / "policy.pt"
    out.write_bytes(b"an earlier policy")
    proc = run("export", "--checkpoint", str(run_dir), "--out", str(out), rc=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "exists; pass --force" in lines[0], proc.stderr
    assert out.read_bytes() == b"an earlier policy"
    run("export", "--checkpoint", str(run_dir), "--out", str(out), "--force")
    assert torch.load(out, weights_only=True)["format"] == "sagmcs-policy-v1"


#: Each shipped policy and what its card claims over greedy, checked on 8 other held-out worlds
#: (small: more CFE and reward, fewer collisions; paper-cpu: more CFE and more reward, and with
#: its action shield fewer collisions).
SHIPPED = [("small", "small-ms-sdrgn.pt", {"cfe": 1, "reward": 1, "collisions": -1}),
           ("paper-cpu", "paper-cpu-ms-sdrgn.pt", {"cfe": 1, "reward": 1, "collisions": -1})]


@pytest.mark.parametrize("preset, name, claims", SHIPPED)
def test_shipped_policies_load_weights_only_and_beat_greedy_as_their_cards_say(preset, name,
                                                                               claims):
    from pathlib import Path
    path = Path(__file__).resolve().parents[2] / "pretrained" / name
    payload = torch.load(path, weights_only=True)
    assert payload["format"] == "sagmcs-policy-v1" and payload["config"]["preset"] == preset
    assert path.stat().st_size < 8 * 1024 * 1024 and "beats the greedy" in payload["card"]["status"]
    out = json.loads(run("compare", "--checkpoint", str(path), "--policy", "greedy", "--episodes",
                         "8", "--seed", "7", "--json").stdout)
    assert out["preset"] == preset
    shipped, greedy = (p["metrics"] for p in out["policies"])
    for metric, sign in claims.items():
        assert sign * (shipped[metric]["mean"] - greedy[metric]["mean"]) > 0, metric


def test_the_compare_table_fits_120_columns_with_every_name_whole():
    """Eight metrics and long policy labels: every line within 120 columns, every heading and
    policy label readable (a label folds, a heading is never cut)."""
    import io

    import numpy as np
    from rich.console import Console

    from sagmcs.cli.compare_commands import HEADINGS, _table
    from sagmcs.compare import COMPARE_METRICS, compare
    rng = np.random.default_rng(0)
    runs = [(label, {name: rng.uniform(0, 4000 if name == "reward" else 1, 16)
                     for name in COMPARE_METRICS})
            for label in ("paper-cpu-s1/latest", "greedy", "random")]
    out = io.StringIO()
    Console(file=out, width=120).print(_table("title", compare(runs), COMPARE_METRICS))
    lines = out.getvalue().splitlines()
    assert max(len(line) for line in lines) <= 120
    header = lines[1]
    assert all(HEADINGS.get(name, name) in header for name in COMPARE_METRICS)
    first_column = "".join(line.split(" ", 1)[0] for line in lines[3:]
                           if line and not line.startswith(" "))
    assert first_column.startswith("paper-cpu-s1/latestgreedyrandom")


def test_a_run_with_an_averaged_policy_evaluates_and_exports_its_average(tmp_path):
    path = tmp_path / "run"
    run("train", "--serial", "--preset", "tiny", "--episodes", "4", "--run-dir", str(path), *QUICK,
        "--set", "learning.policy_average=0.5", "--set", "learning.lr=0.01")
    args = ("--episodes", "2", "--seed", "3", "--json")
    latest = json.loads(run("evaluate", "--checkpoint", str(path), *args).stdout)
    assert latest["policy"].endswith("latest.pt (averaged policy)")
    out = tmp_path / "policy.pt"
    run("export", "--checkpoint", str(path), "--out", str(out))
    exported = json.loads(run("evaluate", "--checkpoint", str(out), *args).stdout)
    assert exported["rows"] == latest["rows"]
