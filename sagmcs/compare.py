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


def describe(values: np.ndarray) -> dict[str, Any]:
    """Mean, sample std, n and the t-based 95 % confidence interval of the mean."""
    x = np.asarray(values, dtype=np.float64)
    n = x.size
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    half = float(stats.t.ppf(0.975, n - 1) * std / np.sqrt(n)) if n > 1 else float("nan")
    return {"mean": mean, "std": std, "n": int(n), "ci95": [mean - half, mean + half]}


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
            cell = describe(result[name])
            cell["p_vs_first"] = None if i == 0 else welch_p(result[name], first[name])
            cell["p_vs_greedy"] = (None if greedy is None or greedy is result
                                   else welch_p(result[name], greedy[name]))
            cells[name] = cell
        rows.append({"policy": label, "metrics": cells})
    return rows
