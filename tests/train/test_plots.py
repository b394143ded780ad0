"""``plot_learning_curves`` and ``sagmcs plot``: one run with its training batches, several runs
as one curve each, and the drained-share and station-visit panels only when the evaluations
record them."""

import json
import subprocess
import sys

import pytest
from PIL import Image

from sagmcs.train.plots import plot_learning_curves


def _run(path, drained=True, n=5, visits=True):
    path.mkdir(parents=True)
    with open(path / "evaluations.jsonl", "w") as f:
        for i in range(n):
            rec = {"episode": 40 * (i + 1), "cfe": {"mean": 0.1 * i, "std": 0.01},
                   "reward": {"mean": 10.0 * i, "std": 1.0}}
            if drained:
                rec["drained_share"] = {"mean": 0.3 - 0.05 * i, "std": 0.02}
            if drained and visits:
                rec["station_visits"] = {"mean": 2.0 + 0.2 * i, "std": 0.3}
            f.write(json.dumps(rec) + "\n")
    with open(path / "training.jsonl", "w") as f:
        for i in range(n):
            f.write(json.dumps({"episode": 40 * i + 20, "train_cfe": 0.05 * i,
                                "train_reward": 5.0 * i}) + "\n")
    return path


def _size(png):
    with Image.open(png) as im:
        return im.size


def _width(png):
    return _size(png)[0]


GRID = (2 * 5 * 110, 2 * 4 * 110)      # four panels, two by two


def test_panels_follow_the_records(tmp_path):
    four = plot_learning_curves(_run(tmp_path / "a"), tmp_path / "a.png")
    three = plot_learning_curves(_run(tmp_path / "b", visits=False), tmp_path / "b.png")
    two = plot_learning_curves(_run(tmp_path / "old", drained=False), tmp_path / "old.png")
    assert _size(four) == GRID
    assert _size(three) == (3 * 5 * 110, 4 * 110) and _size(two) == (2 * 5 * 110, 4 * 110)


def test_several_runs_and_references(tmp_path):
    runs = [_run(tmp_path / f"seed{i}") for i in range(3)]
    refs = {"greedy": {"cfe": {"mean": 0.2}, "reward": {"mean": 30.0},
                       "drained_share": {"mean": 0.03}, "station_visits": {"mean": 1.4}}}
    out = plot_learning_curves(runs, tmp_path / "three.png", refs)
    assert _size(out) == GRID
    # a run without diagnostics among them drops the panel for all
    runs.append(_run(tmp_path / "old", drained=False))
    assert _width(plot_learning_curves(runs, tmp_path / "four.png")) == 2 * 5 * 110


def test_empty_run_is_refused(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no evaluations"):
        plot_learning_curves(tmp_path / "empty", tmp_path / "x.png")
    with pytest.raises(ValueError, match="no such run directory"):
        plot_learning_curves(tmp_path / "missing", tmp_path / "x.png")


def test_cli_takes_repeated_run_dirs(tmp_path):
    runs = [_run(tmp_path / f"s{i}") for i in range(2)]
    proc = subprocess.run([sys.executable, "-m", "sagmcs", "plot", "--run-dir", str(runs[0]),
                           "--run-dir", str(runs[1]), "--out", str(tmp_path / "c.png")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert _size(tmp_path / "c.png") == GRID
