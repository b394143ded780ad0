"""Statistics for comparing policies on the same held-out worlds.

    runs = [("ms-SDRGN", evaluate_network(...)), ("greedy", evaluate_policy(...))]
    table = compare(runs)          # per policy and metric: mean, std, 95 % CI, Welch p-values

Each metric array holds one value per episode; every policy is evaluated on the same seeds, so
row i of every array is the same world. p-values are Welch's unequal-variance t-test (scipy)
against the first policy and, when one is labelled ``greedy``, against greedy."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import stats

from sagmcs.env.metrics import METRIC_NAMES

#: What ``sagmcs compare`` reports: the five metrics and the battery/collision diagnostics.
COMPARE_METRICS = METRIC_NAMES + ("drained_share", "station_visits", "collisions")

#: Quantities that cannot be negative (indices, shares, counts). Their 95 % interval is a
#: percentile bootstrap of the mean (scipy.stats.bootstrap, fixed seed): it stays inside the
#: values' range, where the t interval of a skewed, mostly-zero share or count went below 0. The
#: reward, unbounded and near normal over 100 steps × U UAVs, keeps the t interval.
NONNEGATIVE = frozenset(COMPARE_METRICS) - {"reward"}


def describe(values: np.ndarray, nonnegative: bool = False) -> dict[str, Any]:
    """Mean, sample std, n and the 95 % confidence interval of the mean: t-based, or (for a
    ``nonnegative`` quantity) a percentile bootstrap; ``ci_method`` says which."""
    x = np.asarray(values, dtype=np.float64)
    n = x.size
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    if n < 2:
        ci = [float("nan"), float("nan")]
    elif nonnegative:
        boot = stats.bootstrap((x,), np.mean, confidence_level=0.95, n_resamples=4999,
                               method="percentile", vectorized=True,
                               random_state=np.random.default_rng(0))
        ci = [float(boot.confidence_interval.low), float(boot.confidence_interval.high)]
    else:
        half = float(stats.t.ppf(0.975, n - 1) * std / np.sqrt(n))
        ci = [mean - half, mean + half]
    return {"mean": mean, "std": std, "n": int(n), "ci95": ci,
            "ci_method": "bootstrap" if nonnegative else "t"}


def welch_p(a: np.ndarray, b: np.ndarray) -> float | None:
    """Two-sided Welch t-test p-value of mean(a) ≠ mean(b); None when it is undefined."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.size < 2 or b.size < 2:
        return None
    if a.var() == 0 and b.var() == 0:
        return None if a.mean() == b.mean() else 0.0
    return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def compare(runs: list[tuple[str, dict[str, np.ndarray]]],
            metrics: tuple[str, ...] = COMPARE_METRICS) -> list[dict[str, Any]]:
    """One row per policy: {"policy", "metrics": {name: describe() + p_vs_first, p_vs_greedy}}."""
    if not runs:
        raise ValueError("compare: no policies given")
    first = runs[0][1]
    greedy = next((r for label, r in runs if label == "greedy"), None)
    rows = []
    for i, (label, result) in enumerate(runs):
        cells = {}
        for name in metrics:
            cell = describe(result[name], nonnegative=name in NONNEGATIVE)
            cell["p_vs_first"] = None if i == 0 else welch_p(result[name], first[name])
            cell["p_vs_greedy"] = (None if greedy is None or greedy is result
                                   else welch_p(result[name], greedy[name]))
            cells[name] = cell
        rows.append({"policy": label, "metrics": cells})
    return rows
