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


# --------------------------------------------------------------------------- diagnostics

def _terms(E, U, t):
    """A RewardTerms with distinct, step-dependent values per term."""
    from sagmcs.env.reward import RewardTerms
    base = np.arange(E * U, dtype=float).reshape(E, U) + t
    return RewardTerms(r_self=base, r_swarm=0.1 * base, r_charge=-base, r_energy=1.0 + base,
                       total=2.0 * base, shaping=0.5 - base)


def test_tracker_diagnostics_hand_counted():
    """E = 2, U = 2, 5 steps. Env 0: UAV 0 charges F,T,T,F,T (2 arrivals), UAV 1 T,T,T,T,T (1);
    env 1: UAV 0 never, UAV 1 F,T,F,T,F (2). Visits and collisions are per UAV-episode,
    drained_share and the term means per UAV-step."""
    from sagmcs.env.metrics import DIAGNOSTIC_NAMES
    F, T = False, True
    charging = np.array([[[F, T], [F, F]], [[T, T], [F, T]], [[T, T], [F, F]],
                         [[F, T], [F, T]], [[T, T], [F, F]]])         # (t, E, U)
    collision = np.array([[[T, F], [F, F]], [[F, F], [F, F]], [[T, F], [F, T]],
                          [[F, F], [F, T]], [[F, F], [F, T]]])
    drained = np.array([[[F, T], [F, F]], [[F, F], [F, F]], [[F, F], [T, F]],
                        [[T, F], [T, F]], [[T, F], [T, F]]])
    data = np.array([[1.0, 2.0], [3.0, 4.0]])
    tr = MetricTracker(data, num_uavs=2)
    for t in range(5):
        tr.update(np.zeros((2, 2), bool), np.ones((2, 2)), np.ones((2, 2)), _terms(2, 2, t),
                  drained=drained[t], collision=collision[t], charging=charging[t])
    m = tr.result()
    assert set(DIAGNOSTIC_NAMES) <= set(m) and set(METRIC_NAMES) <= set(m)
    np.testing.assert_allclose(m["station_visits"], [(2 + 1) / 2, (0 + 2) / 2])
    np.testing.assert_allclose(m["collisions"], [2 / 2, 3 / 2])
    np.testing.assert_allclose(m["drained_share"], [3 / 10, 3 / 10])
    terms = [_terms(2, 2, t) for t in range(5)]
    for name in ("r_self", "r_swarm", "r_charge", "r_energy", "shaping"):
        expected = np.sum([getattr(x, name) for x in terms], axis=0).sum(-1) / 10
        np.testing.assert_allclose(m[name], expected, err_msg=name)
    # the task reward is what was passed as ``reward``, not terms.total or terms.learning
    np.testing.assert_allclose(m["reward"], [10.0, 10.0])


def test_station_visits_count_arrivals_not_charging_steps():
    tr = MetricTracker(np.ones((1, 1)), num_uavs=1)
    for c in (False, True, True, False, True, True, True):           # 2 arrivals, 5 charging steps
        tr.update(np.zeros((1, 1), bool), np.ones((1, 1)), np.zeros((1, 1)),
                  charging=np.array([[c]]))
    assert tr.result()["station_visits"][0] == pytest.approx(2.0)
    tr = MetricTracker(np.ones((1, 1)), num_uavs=1)
    for c in (True, True, True):                                      # on a station from t = 1
        tr.update(np.zeros((1, 1), bool), np.ones((1, 1)), np.zeros((1, 1)),
                  charging=np.array([[c]]))
    assert tr.result()["station_visits"][0] == pytest.approx(1.0)


def test_tracker_diagnostics_default_to_zero_and_metrics_unchanged():
    """Without the diagnostic arguments the five metrics are as before and diagnostics are 0;
    a RewardTerms without shaping adds nothing to the shaping mean."""
    from sagmcs.env.reward import RewardTerms
    data = np.array([[1.0, 2.0, 3.0]])
    a, b = MetricTracker(data, 2), MetricTracker(data, 2)
    z = np.zeros((1, 2))
    t = RewardTerms(r_self=z + 1, r_swarm=z + 2, r_charge=z + 3, r_energy=z + 4, total=z)
    for _ in range(3):
        a.update(np.array([[1, 0, 1]], bool), np.array([[0.8, 1.0]]), np.array([[1.0, -0.5]]))
        b.update(np.array([[1, 0, 1]], bool), np.array([[0.8, 1.0]]), np.array([[1.0, -0.5]]), t)
    ma, mb = a.result(), b.result()
    for k in METRIC_NAMES:
        np.testing.assert_allclose(ma[k], mb[k])
    for k in ("drained_share", "station_visits", "collisions", "shaping", "r_self"):
        assert ma[k][0] == 0.0
    np.testing.assert_allclose([mb[k][0] for k in ("r_self", "r_swarm", "r_charge", "r_energy")],
                               [1.0, 2.0, 3.0, 4.0])
    assert mb["shaping"][0] == 0.0


def test_summarize_includes_present_diagnostics_only():
    vals = {k: np.array([1.0, 3.0]) for k in METRIC_NAMES}
    vals["station_visits"] = np.array([2.0, 4.0])
    vals["drained_share"] = np.array([0.0, 0.5])
    s = summarize(vals)
    assert set(s) == set(METRIC_NAMES) | {"station_visits", "drained_share"}
    assert s["station_visits"] == {"mean": pytest.approx(3.0), "std": pytest.approx(1.0)}
    assert s["drained_share"]["mean"] == pytest.approx(0.25)
    assert set(summarize({k: np.ones(2) for k in METRIC_NAMES})) == set(METRIC_NAMES)


class _Constant:
    """Every UAV takes the same action every step (0 = hover, 9 = full thrust east)."""

    def __init__(self, env, action):
        self.shape, self.action = (env.num_envs, env.num_agents), action

    def reset(self):
        pass

    def act(self, obs, info):
        return np.full(self.shape, self.action, dtype=np.int64)


def _count_episode(cfg, policy_factory, num_envs=2, seed=0):
    """Run one episode and count the diagnostics from info and state by hand."""
    from sagmcs.env.batched import SagMcsEnv
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=seed)
    policy = policy_factory(env)
    obs, info = env.reset()
    E, U = env.num_envs, env.num_agents
    drained = np.zeros(E)
    arrivals = np.zeros(E)
    charging_steps = np.zeros(E)
    collisions = np.zeros(E)
    was = np.zeros((E, U), bool)
    truncated = np.zeros(E, bool)
    steps = 0
    while not truncated.all():
        began = info["battery"].copy()
        np.testing.assert_array_equal(began, env.state.battery)
        drained += (began <= 0.0).sum(-1)
        obs, _, _, truncated, info = env.step(policy.act(obs, info))
        arrivals += (info["charging"] & ~was).sum(-1)
        charging_steps += info["charging"].sum(-1)
        collisions += info["collision"].sum(-1)
        was = info["charging"].copy()
        steps += 1
    return dict(fm=info["final_metrics"], drained=drained / (steps * U), arrivals=arrivals / U,
                charging=charging_steps, collisions=collisions / U)


def test_env_drained_share_with_tiny_battery():
    """battery_capacity = 3: a hovering UAV (e ≈ 1) is empty after 3 steps and stays empty."""
    from sagmcs.config import load_config
    cfg = load_config("small", ["env.battery_capacity=3"])
    c = _count_episode(cfg, lambda env: _Constant(env, 0))
    fm = c["fm"]
    assert np.all(fm["drained_share"] > 0.9)
    np.testing.assert_allclose(fm["drained_share"], c["drained"])
    assert np.all(c["charging"] == 0)                 # nobody starts on a station
    np.testing.assert_array_equal(fm["station_visits"], 0.0)
    # a battery that outlasts the episode never drains
    c = _count_episode(load_config("small", ["env.battery_capacity=1000"]),
                       lambda env: _Constant(env, 0))
    np.testing.assert_array_equal(c["fm"]["drained_share"], 0.0)


def test_env_station_visits_and_collisions_match_hand_counts():
    from sagmcs.config import load_config
    from sagmcs.policies import make_policy
    cfg = load_config("small")
    greedy = _count_episode(cfg, lambda env: make_policy("greedy", env))
    hover = _count_episode(cfg, lambda env: _Constant(env, 0))
    np.testing.assert_allclose(greedy["fm"]["station_visits"], greedy["arrivals"])
    assert np.all(greedy["arrivals"] > 0)            # the greedy policy recharges
    # a UAV stays on a station for several steps: per-step counting would give more
    assert np.all(greedy["charging"] > greedy["arrivals"] * cfg.env.num_uavs)
    np.testing.assert_array_equal(hover["fm"]["station_visits"], 0.0)
    assert np.all(greedy["fm"]["station_visits"] > hover["fm"]["station_visits"])
    east = _count_episode(cfg, lambda env: _Constant(env, 9))
    assert np.all(east["collisions"] > 0)            # everyone reaches the east edge
    np.testing.assert_allclose(east["fm"]["collisions"], east["collisions"])
    np.testing.assert_allclose(greedy["fm"]["collisions"], greedy["collisions"])


def test_evaluate_policy_returns_diagnostics():
    from sagmcs.config import load_config
    from sagmcs.env.metrics import DIAGNOSTIC_NAMES
    from sagmcs.rollout import evaluate_policy
    cfg = load_config("small", ["env.battery_capacity=3"])
    out = evaluate_policy(cfg, lambda env: _Constant(env, 0), episodes=2, seed=5)
    assert set(out) == set(METRIC_NAMES) | set(DIAGNOSTIC_NAMES)
    assert all(v.shape == (2,) for v in out.values())
    # batch 0 of the evaluation is SagMcsEnv(seed=5): the same episodes as counting by hand
    c = _count_episode(cfg, lambda env: _Constant(env, 0), num_envs=2, seed=5)
    np.testing.assert_allclose(out["drained_share"], c["drained"])
    assert np.all(out["drained_share"] > 0)
    assert set(summarize(out)) == set(out)
