"""Study grids (sagmcs.experiment): the trials of each study, the manifest that makes a grid
resumable, trial states read from ordinary run directories, and the pooled statistics."""

import json
import socket
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from sagmcs.config import ConfigError
from sagmcs.experiment import STUDIES, Grid
from sagmcs.experiment.grid import trial_lock
from sagmcs.experiment.report import pooled_table, to_markdown
from sagmcs.models import ABLATIONS
from sagmcs.train.serial import train_serial

QUICK = ("learning.episodes=4", "env.episode_length=10", "replay.min_size=20",
         "learning.batch_size=8", "eval.episodes=2", "eval.interval_updates=8")


def test_studies_cover_the_papers_tables_and_figures():
    assert [v.label for v in STUDIES["table1"].variants] == ["ms-SDRGN", "DGN", "MAAC", "DQN"]
    table3 = STUDIES["table3"].variants
    ablations = {v.label: v.overrides for v in table3[1:]}
    assert ablations == {f"ms-SDRGN{name}": tuple(f"model.{k}={str(x).lower()}" for k, x in o.items())
                         for name, o in ABLATIONS.items()}
    assert STUDIES["fig6"].eval_dropouts == tuple(round(0.1 * i, 1) for i in range(11))
    fig7 = STUDIES["fig7"].variants
    assert sorted({v.x for v in fig7}) == [0.5, 1.0, 1.5, 2.0] and len(fig7) == 8


def test_trials_are_variant_times_seed_with_their_own_config(tmp_path):
    grid = Grid.create(tmp_path / "g", "table1", "tiny", 2, QUICK)
    trials = grid.trials()
    assert [t.name for t in trials][:5] == [      # seed-major: a half-run grid has every variant
        "ms-sdrgn/seed0", "dgn/seed0", "maac/seed0", "dqn/seed0", "ms-sdrgn/seed1"]
    assert {t.config.learning.seed for t in trials} == {0, 1}
    assert trials[1].config.model.kind == "dgn" and trials[0].config.model.kind == "ms_sdrgn"
    assert all(t.config.learning.episodes == 4 for t in trials)
    assert json.loads((tmp_path / "g" / "experiment.json").read_text())["study"] == "table1"
    assert Grid.open(tmp_path / "g").manifest() == grid.manifest()


def test_another_experiment_in_the_same_directory_is_refused(tmp_path):
    Grid.create(tmp_path / "g", "fig6", "tiny", 1, QUICK)
    assert Grid.create(tmp_path / "g", "fig6", "tiny", 1, QUICK).seeds == 1    # the same: fine
    with pytest.raises(ConfigError, match="seeds 1 .asked 2."):
        Grid.create(tmp_path / "g", "fig6", "tiny", 2, QUICK)
    with pytest.raises(ConfigError, match="unknown study"):
        Grid.create(tmp_path / "h", "table9", "tiny", 1)
    with pytest.raises(ConfigError, match="not an experiment directory"):
        Grid.open(tmp_path / "nothing")


def test_trial_states_follow_the_run_directory(tmp_path):
    grid = Grid.create(tmp_path / "g", "fig6", "tiny", 1, QUICK)
    first, second = grid.trials()
    assert first.status().state == "new"

    def stop(row):
        if row.get("episode", 0) >= 2 and row.get("evaluation") is None:
            raise KeyboardInterrupt

    train_serial(first.config, first.path, on_progress=stop)
    status = first.status()
    assert status.state == "interrupted" and status.episodes == 2 and status.total == 4
    with trial_lock(first.path):                   # another process trains it now
        assert first.status().state == "running"
    assert first.status().state == "interrupted"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    (first.path / "trial.lock").write_text(f"{socket.gethostname()} {dead}\n")
    assert first.status().state == "interrupted"   # a lock left by a dead process is stale
    train_serial(first.config, first.path, resume=True)
    status = first.status()
    assert status.state == "done" and status.episodes == 4 and status.best_cfe is not None
    # a directory that holds another config is not taken for the trial
    train_serial(first.config, second.path)
    assert second.status().state == "mismatch" and "comm_dropout" in second.status().detail


def test_pooled_statistics_match_scipy():
    rng = np.random.default_rng(0)
    keys = ("reward", "cfe", "coverage", "fairness", "energy", "drained_share",
            "station_visits", "collisions", "r_self", "r_swarm", "r_charge", "r_energy", "shaping")

    def result(loc):
        return {k: rng.normal(loc, 1.0, 16) for k in keys}

    a0, a1, b0, greedy = result(1.0), result(1.2), result(0.0), result(0.5)
    table = pooled_table({"A": [(0, a0), (1, a1)], "B": [(0, b0)]}, [("greedy", greedy)])
    rows = {r["policy"]: r["metrics"]["cfe"] for r in table["rows"]}
    pooled_a = np.concatenate([a0["cfe"], a1["cfe"]])
    assert rows["A"]["n"] == 32 and rows["A"]["mean"] == pytest.approx(pooled_a.mean())
    assert rows["A"]["std"] == pytest.approx(pooled_a.std(ddof=1))
    reward = np.concatenate([a0["reward"], a1["reward"]])     # the reward's is the t interval
    half = stats.t.ppf(0.975, 31) * reward.std(ddof=1) / np.sqrt(32)
    got = {r["policy"]: r["metrics"]["reward"] for r in table["rows"]}["A"]["ci95"]
    assert got == pytest.approx([reward.mean() - half, reward.mean() + half])
    assert rows["A"]["ci_method"] == "bootstrap" and rows["A"]["ci95"][0] < pooled_a.mean()
    p = stats.ttest_ind(b0["cfe"], pooled_a, equal_var=False).pvalue
    assert rows["B"]["p_vs_first"] == pytest.approx(p)
    p = stats.ttest_ind(pooled_a, greedy["cfe"], equal_var=False).pvalue
    assert rows["A"]["p_vs_greedy"] == pytest.approx(p)
    assert [s["seed"] for s in table["per_seed"]["A"]] == [0, 1]
    assert table["per_seed"]["A"][1]["cfe"] == pytest.approx(a1["cfe"].mean())
    report = {"title": "t", "preset": "tiny", "seeds": 2, "checkpoint": "best", "episodes": 16,
              "seed": 1, "tables": [{"eval_dropout": None, **table}], "paper": None,
              "trials": {}}
    assert "| A | " in to_markdown(report) and "p " in to_markdown(report)
    across = table["across_seeds"]["A"]["cfe"]
    assert across["seeds"] == pytest.approx([a0["cfe"].mean(), a1["cfe"].mean()])
    assert across["iqm"] == pytest.approx(np.mean(across["seeds"]))   # 2 seeds: nothing trimmed
    assert "Across training seeds" in to_markdown(report) and "| A | 2 |" in to_markdown(report)
    assert "nan" not in to_markdown(report)                  # B has one seed: no interval, said so
    assert "| B | 1 | " in to_markdown(report) and "(one seed: no interval)" in to_markdown(report)


def test_seed_statistics_are_the_iqm_and_a_bootstrap_interval_over_seeds():
    from sagmcs.experiment.seeds import seed_statistics
    x = [0.70, 0.80, 0.82, 0.85, 0.99, 0.20, 0.81, 0.83]
    s = seed_statistics(x)
    assert s["iqm"] == pytest.approx(stats.trim_mean(x, 0.25))
    assert s["iqm"] == pytest.approx(np.mean(sorted(x)[2:6]))          # the middle half
    assert min(x) <= s["ci95"][0] < s["iqm"] < s["ci95"][1] <= max(x)
    assert seed_statistics(x)["ci95"] == s["ci95"]                      # fixed bootstrap seed
    one = seed_statistics([0.5])
    assert one["iqm"] == 0.5 and all(np.isnan(one["ci95"]))
    assert seed_statistics([0.5, 0.5])["ci95"] == [0.5, 0.5]


def test_marl_eval_layout_nests_env_task_algorithm_run_and_steps():
    from sagmcs.experiment.seeds import marl_eval_layout
    heldout = {"cfe": np.array([0.5, 0.7]), "reward": np.array([10.0, 12.0])}
    evals = [{"step": 100, "cfe": {"mean": 0.4}, "reward": {"mean": 8.0}},
             {"step": 200, "cfe": {"mean": 0.6}, "reward": {"mean": 9.0}}]
    layout = marl_eval_layout("sagmcs", "paper-cpu", {"ms-SDRGN": [(3, heldout, evals)]})
    run = layout["sagmcs"]["paper-cpu"]["ms-SDRGN"]["run_3"]
    assert run["step_1"] == {"step_count": 200, "cfe": [0.6], "reward": [9.0]}
    assert run["absolute_metrics"] == {"cfe": [0.5, 0.7], "reward": [10.0, 12.0]}
    json.dumps(layout)                                                  # plain JSON
