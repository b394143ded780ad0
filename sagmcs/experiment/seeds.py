"""Statistics across training seeds, as rliable (Agarwal et al. 2021) and marl-eval report
them, next to the per-episode Welch tests of :mod:`sagmcs.compare`: each seed's mean score, the
interquartile mean (IQM) over seeds and a 95 % stratified-bootstrap interval of it, and an
export of the per-episode results in marl-eval's JSON layout.

    stats = seed_statistics([0.81, 0.84, 0.79])   # {"seeds", "iqm", "ci95", "n"}
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from scipy import stats

#: Metrics the seed statistics are given for.
SEED_METRICS = ("cfe", "reward", "coverage", "fairness", "energy", "collisions")


def iqm(scores: np.ndarray, axis: int = -1) -> np.ndarray:
    """The interquartile mean: the mean of the middle 50 % (scipy.stats.trim_mean, 25 % cut
    on each side; rliable's aggregate)."""
    return stats.trim_mean(scores, 0.25, axis=axis)


def seed_statistics(per_seed: Iterable[float]) -> dict[str, Any]:
    """Per-seed scores, their IQM and its 95 % percentile-bootstrap interval over seeds
    (scipy.stats.bootstrap, fixed seed). With one task (one world distribution) rliable's
    stratified bootstrap resamples the seeds; with one seed there is no interval (NaN)."""
    x = np.asarray(list(per_seed), dtype=np.float64)
    ci = [float("nan"), float("nan")]
    if x.size >= 2 and np.ptp(x) > 0:
        boot = stats.bootstrap((x,), iqm, confidence_level=0.95, n_resamples=4999,
                               method="percentile", vectorized=True,
                               random_state=np.random.default_rng(0))
        ci = [float(boot.confidence_interval.low), float(boot.confidence_interval.high)]
    elif x.size >= 2:
        ci = [float(x[0]), float(x[0])]
    return {"seeds": x.tolist(), "n": int(x.size), "iqm": float(iqm(x)) if x.size else float("nan"),
            "ci95": ci}


def marl_eval_layout(env_name: str, task: str,
                     runs: dict[str, list[tuple[int, dict[str, np.ndarray], list[dict]]]]
                     ) -> dict[str, Any]:
    """marl-eval's JSON layout, ``{env: {task: {algorithm: {"run_<seed>": {"step_<i>": {
    "step_count", metric: [mean]}, "absolute_metrics": {metric: [one value per episode]}}}}}}``.
    ``runs``: per algorithm, (seed, held-out per-episode metrics, validation records of
    evaluations.jsonl) of each training seed."""
    algorithms = {}
    for algorithm, seeds in runs.items():
        algorithms[algorithm] = {}
        for seed, heldout, evaluations in seeds:
            run = {f"step_{i}": {"step_count": int(e["step"]),
                                 **{k: [float(e[k]["mean"])] for k in SEED_METRICS if k in e}}
                   for i, e in enumerate(evaluations)}
            run["absolute_metrics"] = {k: np.asarray(heldout[k], np.float64).tolist()
                                       for k in SEED_METRICS if k in heldout}
            algorithms[algorithm][f"run_{seed}"] = run
    return {env_name: {task: algorithms}}


def read_evaluations(run_dir: Path) -> list[dict[str, Any]]:
    path = Path(run_dir) / "evaluations.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


__all__ = ["SEED_METRICS", "iqm", "seed_statistics", "marl_eval_layout", "read_evaluations"]
