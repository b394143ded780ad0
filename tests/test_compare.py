"""The statistics of ``sagmcs compare``: checked against scipy and by hand."""

import numpy as np
import pytest
from scipy import stats

from sagmcs.compare import COMPARE_METRICS, compare, describe, welch_p


def test_describe_is_the_t_interval():
    x = np.array([1.0, 2.0, 4.0, 7.0])
    d = describe(x)
    half = stats.t.ppf(0.975, 3) * x.std(ddof=1) / 2.0
    assert d["mean"] == pytest.approx(3.5) and d["std"] == pytest.approx(x.std(ddof=1))
    assert d["ci95"] == pytest.approx([3.5 - half, 3.5 + half]) and d["n"] == 4


def test_nonnegative_quantities_get_a_bootstrap_interval_inside_their_range():
    """A mostly-zero share (the drained share of a good policy): the t interval goes below 0, the
    percentile bootstrap stays in [min, max] and is the same on every call (fixed seed)."""
    x = np.zeros(128)
    x[:3] = [0.04, 0.3, 0.5]
    t = describe(x)
    assert t["ci95"][0] < 0 and t["ci_method"] == "t"
    b = describe(x, nonnegative=True)
    assert b["ci_method"] == "bootstrap" and b["mean"] == t["mean"]
    assert 0.0 <= b["ci95"][0] < b["mean"] < b["ci95"][1] <= x.max()
    assert describe(x, nonnegative=True)["ci95"] == b["ci95"]
    same = describe(np.full(8, 2.0), nonnegative=True)
    assert same["ci95"] == pytest.approx([2.0, 2.0])
    rows = compare([("learned", {name: x for name in COMPARE_METRICS})])
    cells = rows[0]["metrics"]
    assert cells["reward"]["ci_method"] == "t"
    assert all(cells[name]["ci_method"] == "bootstrap" for name in COMPARE_METRICS if name != "reward")


def test_welch_matches_scipy_and_differs_from_pooled():
    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 1, 40), rng.normal(0.5, 3, 12)
    p = welch_p(a, b)
    assert p == pytest.approx(stats.ttest_ind(a, b, equal_var=False).pvalue)
    assert p != pytest.approx(stats.ttest_ind(a, b, equal_var=True).pvalue)


def test_welch_edge_cases():
    assert welch_p(np.ones(5), np.ones(5)) is None
    assert welch_p(np.ones(5), np.zeros(5)) == 0.0
    assert welch_p(np.ones(1), np.zeros(5)) is None


def _result(rng, shift):
    return {name: rng.normal(shift, 1.0, 64) for name in COMPARE_METRICS}


def test_compare_rows_p_values_against_first_and_greedy():
    rng = np.random.default_rng(1)
    a, g, r = _result(rng, 2.0), _result(rng, 0.0), _result(rng, 0.1)
    rows = compare([("learned", a), ("greedy", g), ("random", r)])
    assert [row["policy"] for row in rows] == ["learned", "greedy", "random"]
    first, greedy, rand = (row["metrics"]["cfe"] for row in rows)
    assert first["p_vs_first"] is None and first["p_vs_greedy"] < 1e-6
    assert greedy["p_vs_first"] == pytest.approx(first["p_vs_greedy"]) and greedy["p_vs_greedy"] is None
    assert rand["p_vs_greedy"] > 0.01 and rand["p_vs_first"] < 1e-6
    with pytest.raises(ValueError, match="no policies"):
        compare([])
