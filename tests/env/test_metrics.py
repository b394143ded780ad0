"""Coverage index, fairness, energy and CFE (DESIGN §1.7) against hand computation.

w_t(k) counts the steps 1..t in which PoI k was within R_cov of a UAV that was active (φ > 0 at the
start of the step); c_t = Σ w·d / (K·t); f_t = (Σ w·d)² / (K·Σ (w·d)²), 0 when nothing was covered;
e_t = mean e over UAVs and steps; CFE = c·f/e. The reset observation (t = 0) is not a step.
"""

from __future__ import annotations

import numpy as np
import pytest

from sagmcs.env.metrics import (METRIC_NAMES, MetricTracker, cfe_index, coverage_index,
                                episode_metrics, fairness_index, summarize)

W = np.array([[2, 0, 1, 3]])
D = np.array([[1.0, 2.0, 3.0, 6.0]])


def test_coverage_index_hand_computed():
    # Σ w·d = 2 + 0 + 3 + 18 = 23; K = 4; t = 3
    np.testing.assert_allclose(coverage_index(W, D, 3), [23 / 12])


def test_fairness_index_hand_computed():
    # (Σ wd)² / (K Σ wd²) = 23² / (4·(4 + 0 + 9 + 324))
    np.testing.assert_allclose(fairness_index(W, D), [529 / 1348])


def test_fairness_range_and_zero_when_nothing_covered():
    K = 5
    d = np.array([[1.0, 2.0, 3.0, 4.0, 5.0]] * 4)
    w = np.zeros((4, K), dtype=np.int64)
    w[1, 2] = 7                                      # one PoI covered → 1/K
    w[2] = [5, 5, 5, 5, 5]                           # w·d not uniform
    w[3] = [60, 30, 20, 15, 12]                      # w·d = 60 everywhere → 1
    f = fairness_index(w, d)
    assert f[0] == 0.0
    assert f[1] == pytest.approx(1.0 / K)
    wd = w[2] * d[2]
    assert f[2] == pytest.approx(wd.sum() ** 2 / (K * (wd ** 2).sum()))
    assert f[3] == pytest.approx(1.0)
    assert np.all(f[1:] >= 1.0 / K - 1e-12) and np.all(f <= 1.0 + 1e-12)
    assert np.isfinite(f).all()


def test_cfe_index():
    np.testing.assert_allclose(cfe_index(np.array([0.5, 0.2]), np.array([0.8, 1.0]),
                                         np.array([0.7, 1.0])), [0.5 * 0.8 / 0.7, 0.2])


def test_episode_metrics_all_five():
    m = episode_metrics(W, D, 3, energy_sum=np.array([9.6]), num_uavs=4,
                        reward_sum=np.array([-12.5]))
    assert set(m) == set(METRIC_NAMES)
    c, f, e = 23 / 12, 529 / 1348, 9.6 / 12
    np.testing.assert_allclose(m["coverage"], [c])
    np.testing.assert_allclose(m["fairness"], [f])
    np.testing.assert_allclose(m["energy"], [e])
    np.testing.assert_allclose(m["cfe"], [c * f / e])
    np.testing.assert_allclose(m["reward"], [-12.5])


def test_tracker_accumulates_steps():
    data = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0]])
    tr = MetricTracker(data, num_uavs=2)
    covered = [np.array([[1, 0, 0], [0, 0, 0]], bool), np.array([[1, 1, 0], [0, 0, 1]], bool),
               np.array([[0, 0, 0], [0, 0, 1]], bool)]
    energy = [np.array([[1.0, 0.7], [0.8, 0.8]])] * 3
    rew = [np.array([[1.0, -1.0], [0.5, 0.5]])] * 3
    for c, e, r in zip(covered, energy, rew):
        tr.update(c, e, r)
    m = tr.result()
    w = np.array([[2, 1, 0], [0, 0, 2]])
    np.testing.assert_array_equal(tr.w, w)
    wd = w * data
    np.testing.assert_allclose(m["coverage"], wd.sum(1) / (3 * 3))
    np.testing.assert_allclose(m["fairness"], wd.sum(1) ** 2 / (3 * (wd ** 2).sum(1)))
    np.testing.assert_allclose(m["energy"], [1.7 * 3 / 6, 1.6 * 3 / 6])
    np.testing.assert_allclose(m["reward"], [0.0, 3.0])
    np.testing.assert_allclose(m["cfe"], m["coverage"] * m["fairness"] / m["energy"])


def test_summarize_mean_std():
    vals = {k: np.array([1.0, 3.0]) * (i + 1) for i, k in enumerate(METRIC_NAMES)}
    s = summarize(vals)
    for i, k in enumerate(METRIC_NAMES):
        assert s[k]["mean"] == pytest.approx(2.0 * (i + 1))
        assert s[k]["std"] == pytest.approx(1.0 * (i + 1))


def test_final_metrics_end_to_end(helpers):
    """tiny preset (T = 40, E_cap = 20). UAV 0 starts with φ = 0.12 over PoI 0: it senses in
    steps 1–3 (φ = 0.12, 0.07, 0.02 at their start) and is drained afterwards. UAV 1 hovers on a
    station over PoI 1 (recharged every step). UAVs 2, 3 cover nothing. So w = [3, 40, 0]."""
    cfg = helpers.scene_config("tiny", comm_dropout=0.0, battery_capacity=20.0)
    env_cfg = cfg.env
    stations = np.array([[30.0, 30.0], [50.0, 50.0], [10.0, 50.0]])
    pois = np.array([[11.0, 11.0], [30.5, 31.0], [45.0, 10.0]])
    data = np.array([2.0, 3.0, 4.0])
    world = helpers.build_world(env_cfg, pois, data, stations, helpers.empty_grid(env_cfg))
    uav_xy = [[10.5, 10.5], [30.2, 30.2], [20.5, 40.5], [50.5, 20.5]]
    state = helpers.make_state(env_cfg, uav_xy, battery=[0.12, 1.0, 1.0, 1.0])
    env = helpers.forced_env(cfg, world, state)
    T = env_cfg.episode_length
    rewards, energies, covered = [], [], []
    for t in range(T):
        _, r, term, trunc, info = env.step(np.zeros((1, 4), dtype=np.int64))
        rewards.append(r)
        energies.append(info["energy"])
        covered.append(info["covered"])
        assert not term.any()
        assert trunc.all() == (t == T - 1)
        assert ("final_metrics" in info) == (t == T - 1)
    w = np.sum(covered, axis=0)[0]
    np.testing.assert_array_equal(w, [3, T, 0])
    fm = info["final_metrics"]
    wd = w * data
    c = wd.sum() / (3 * T)
    f = wd.sum() ** 2 / (3 * (wd ** 2).sum())
    e = np.sum(energies) / (T * 4)
    assert e == pytest.approx(1.0, abs=1e-3)                 # everyone hovers
    np.testing.assert_allclose(fm["coverage"], [c])
    np.testing.assert_allclose(fm["fairness"], [f])
    np.testing.assert_allclose(fm["energy"], [e])
    np.testing.assert_allclose(fm["cfe"], [c * f / e])
    np.testing.assert_allclose(fm["reward"], [np.sum(rewards)])
    # env.metrics() agrees with the final metrics at t = T.
    for k in METRIC_NAMES:
        np.testing.assert_allclose(env.metrics()[k], fm[k])


def test_metrics_before_any_step_raises(helpers):
    from sagmcs.env import make_env
    env = make_env("tiny", seed=0)
    env.reset()
    with pytest.raises(ValueError):
        env.metrics()
