"""Energy model and battery (DESIGN §1.3), pure functions and SagMcsEnv.step end to end.

Implementation choices checked here:
- the speed fed to e(v) is |v'| after the action (and after a collision, which sets v' = 0), in m/s
  via meters_per_cell = 2.5 / s, so the energy curve is scale-free;
- a UAV is *active* (senses, earns coverage reward) this step iff φ > 0 at the start of the step;
- ε = φ after this step's consumption, max(φ − e / E_cap, 0), is what the reward uses;
- charging is decided on the end-of-step position (distance to the nearest station <= R_charge) and
  sets φ = 1 for the next step (the state's battery and info["battery"]), not ε of this step.
The end-to-end tests reset a SagMcsEnv, then replace its world and state with hand-made ones.
"""

from __future__ import annotations

import numpy as np
import pytest

from sagmcs.config import load_config
from sagmcs.env import physics


def _energy_cfg():
    return load_config("paper").env.energy


def _p_t(v):
    """P_T(v) of DESIGN §1.3 for v >= v_h (the regime where the formula is unambiguous)."""
    C_D, A, rho, W, b = 1.0, 0.2, 1.225, 8.4, 0.5
    return 0.5 * C_D * A * rho * v ** 3 + W ** 2 / (rho * b ** 2 * v)


# --------------------------------------------------------------------------- curve

def test_rotor_power_formula_above_hover_speed():
    cfg = _energy_cfg()
    v = np.array([1.0, 1.5, 2.0, 5.0, 7.3, 10.0])
    np.testing.assert_allclose(physics.rotor_power(cfg, v), _p_t(v), rtol=1e-12)


def test_rotor_power_follows_every_airframe_constant():
    """C_D, A, ρ, W and b enter as in eq. 5 (the defaults C_D = 1 would hide C_D·x versus x/C_D)."""
    from dataclasses import replace
    cfg = replace(_energy_cfg(), drag_coefficient=0.6, front_area=0.3, air_density=1.1,
                  weight=9.0, width=0.4)
    v = np.array([2.0, 5.0, 9.0])
    want = 0.5 * 0.6 * 0.3 * 1.1 * v ** 3 + 9.0 ** 2 / (1.1 * 0.4 ** 2 * v)
    np.testing.assert_allclose(physics.rotor_power(cfg, v), want, rtol=1e-12)


def test_eta_e_is_half_over_power_at_hover_speed():
    """DESIGN: η_e = 0.5 / P_T(v_h), so e(v) = 0.5 + 0.5·P_T(v)/P_T(v_h) and e(v_h) = 1 exactly."""
    cfg = _energy_cfg()
    v = np.array([1.0, 2.0, 3.0, 5.0, 8.0, 10.0])
    expected = 0.5 + 0.5 * _p_t(v) / _p_t(1.0)
    np.testing.assert_allclose(physics.step_energy(cfg, v), expected, rtol=1e-12)
    assert physics.step_energy(cfg, np.asarray(1.0)) == pytest.approx(1.0, abs=1e-12)


def test_energy_curve_values_of_design():
    cfg = _energy_cfg()
    e = lambda v: float(physics.step_energy(cfg, np.asarray(float(v))))  # noqa: E731
    assert e(0.0) == pytest.approx(1.00, abs=1e-3)       # hovering
    assert e(0.5) == pytest.approx(1.00, abs=1e-3)       # below v_h the UAV pays for hovering
    assert e(2.0) == pytest.approx(0.75, abs=5e-3)
    assert e(5.0) == pytest.approx(0.633, abs=5e-4)      # cruising
    assert e(10.0) == pytest.approx(0.82, abs=5e-3)      # full speed
    assert e(0.0) > e(5.0) and e(10.0) > e(5.0)


def test_energy_minimum_at_cruising_speed():
    cfg = _energy_cfg()
    v = np.linspace(0.0, 12.0, 120_001)
    e = physics.step_energy(cfg, v)
    i = int(np.argmin(e))
    assert v[i] == pytest.approx(5.0, abs=0.02)
    # analytic minimum of P_T: v⁴ = W² / (1.5·C_D·A·ρ²·b²)
    v_star = (8.4 ** 2 / (1.5 * 1.0 * 0.2 * 1.225 ** 2 * 0.5 ** 2)) ** 0.25
    assert v[i] == pytest.approx(v_star, abs=1e-3)
    assert e[i] == pytest.approx(0.633, abs=5e-4)
    above = v >= 1.0
    d = np.diff(e[above])
    vv = v[above][1:]
    assert np.all(d[vv < v_star - 1e-3] < 0) and np.all(d[vv > v_star + 1e-3] > 0)


@pytest.mark.parametrize("preset,scale", [("paper", None), ("small", None), ("tiny", None),
                                          ("paper", 0.7), ("paper", 1.3)])
def test_energy_is_scale_free(preset, scale):
    """Half thrust cruises at 5 m/s and full thrust at 10 m/s at every scale."""
    overrides = [] if scale is None else [f"env.scale={scale}"]
    cfg = load_config(preset, overrides).env
    for action, mps in ((1, 5.0), (9, 10.0)):
        v = np.zeros((1, 1, 2))
        for _ in range(60):
            v, _ = physics.integrate(cfg, v, np.array([[action]]))
        speed = np.linalg.norm(v) * cfg.meters_per_cell
        assert speed == pytest.approx(mps, rel=1e-9)
    assert cfg.meters_per_cell == pytest.approx(2.5 / cfg.scale)


# --------------------------------------------------------------------------- end to end

def _tiny_scene(helpers, battery, uav_xy, uav_v=None, obstacles=(), pois=None):
    """tiny preset (L = 60, R_charge = 1.5, R_cov = 3, E_cap = 20, U = 4, C = 3), no dropout."""
    cfg = helpers.scene_config("tiny", comm_dropout=0.0)
    env_cfg = cfg.env
    stations = np.array([[30.0, 30.0], [50.0, 50.0], [10.0, 50.0]])
    if pois is None:
        pois = np.array([[11.0, 11.0], [40.0, 10.0]])
    data = np.full(len(pois), 3.0)
    grid = helpers.empty_grid(env_cfg)
    for i, j in obstacles:
        grid[i, j] = True
    world = helpers.build_world(env_cfg, pois, data, stations, grid)
    state = helpers.make_state(env_cfg, uav_xy, uav_v, battery)
    return cfg, helpers.forced_env(cfg, world, state)


def test_battery_consumption_and_charging_end_to_end(helpers):
    e_hover = float(physics.step_energy(_energy_cfg(), np.asarray(0.0)))
    e_full = float(physics.step_energy(_energy_cfg(), np.asarray(10.0)))
    uav_xy = [[10.5, 10.5],      # 0: hovers far from stations
              [30.2, 30.2],      # 1: hovers on station 0 → charging
              [48.0, 50.0],      # 2: 2 cells from station 1, flies in → charging at end of step
              [31.0, 30.0]]      # 3: starts within R_charge of station 0, flies out → not charging
    uav_v = [[0, 0], [0, 0], [1.2, 0], [1.2, 0]]
    cfg, env = _tiny_scene(helpers, [1.0, 0.5, 0.3, 0.8], uav_xy, uav_v)
    _, r, _, _, info = env.step(np.array([[0, 0, 9, 9]]))
    cap = cfg.env.battery_capacity
    np.testing.assert_allclose(info["energy"][0], [e_hover, e_hover, e_full, e_full])
    np.testing.assert_array_equal(info["charging"][0], [False, True, True, False])
    np.testing.assert_allclose(env.state.uav_xy[0, 2], [49.2, 50.0])
    np.testing.assert_allclose(env.state.uav_xy[0, 3], [32.2, 30.0])
    expected_next = [1.0 - e_hover / cap, 1.0, 1.0, 0.8 - e_full / cap]
    np.testing.assert_allclose(info["battery"][0], expected_next)
    np.testing.assert_allclose(env.state.battery[0], expected_next)

    # The reward of a charging UAV uses ε (after consumption), not the refilled φ = 1.
    terms = env.last_terms
    eps = np.array([1.0 - e_hover / cap, 0.5 - e_hover / cap, 0.3 - e_full / cap,
                    0.8 - e_full / cap])
    live = ((terms.r_self + terms.r_swarm) * eps + terms.r_charge * (1 - eps)) * terms.r_energy
    np.testing.assert_allclose(r[0], live[0])
    # Charging UAVs get the +2 bonus in r_charge.
    L = cfg.env.map_size
    dist = np.array([np.hypot(30 - 10.5, 30 - 10.5), np.hypot(0.2, 0.2), 0.8, 2.2])
    np.testing.assert_allclose(terms.r_charge[0], -dist / (np.sqrt(2) * L) + [0, 2, 2, 0])

    # The next step starts from φ = 1 for the charged UAVs.
    _, _, _, _, info2 = env.step(np.array([[0, 0, 0, 0]]))
    e2 = info2["energy"][0]
    assert info2["charging"][0, 1] and info2["battery"][0, 1] == 1.0
    np.testing.assert_allclose(env.last_terms.r_energy[0], 1.0 / e2)
    np.testing.assert_allclose(info2["battery"][0, 0], expected_next[0] - e2[0] / cap)


def test_battery_clipped_at_zero_and_drained_uav_still_flies(helpers):
    """φ = 0.01 at the start: active this step (senses, live reward with ε = 0); φ = 0 at the
    start: inactive, covers nothing, reward r_charge − 1 − p, but still moves and communicates."""
    uav_xy = [[11.5, 11.5],      # 0: near PoI 0, battery 0.01
              [40.5, 10.5],      # 1: near PoI 1, battery 0 (drained)
              [12.5, 12.5],      # 2: full battery, 2 cells from UAV 0 (link)
              [41.5, 10.5]]      # 3: drained, 1 cell from UAV 1 (link)
    uav_v = [[0, 0], [1.2, 0], [0, 0], [0, 0]]
    cfg, env = _tiny_scene(helpers, [0.01, 0.0, 1.0, 0.0], uav_xy, uav_v,
                           pois=np.array([[11.0, 11.0], [40.0, 10.0]]))
    _, r, _, _, info = env.step(np.array([[0, 0, 0, 0]]))
    np.testing.assert_array_equal(info["battery"][0, :2], [0.0, 0.0])
    np.testing.assert_array_equal(info["battery"][0, 3], 0.0)
    # UAV 1 still flies: v = 1.2 → v' = 0.6 → displacement 0.9.
    np.testing.assert_allclose(env.state.uav_xy[0, 1], [41.4, 10.5])
    # PoI 1 is only near drained UAVs 1 and 3: not covered. PoI 0 is covered by UAVs 0 and 2.
    np.testing.assert_array_equal(info["covered"][0], [True, False])
    # Drained UAVs still communicate.
    assert info["adjacency"][0, 1, 3] and info["adjacency"][0, 0, 2]
    terms = env.last_terms
    L = cfg.env.map_size
    d_station = np.array([np.hypot(30 - 11.5, 30 - 11.5), np.hypot(30 - 41.4, 30 - 10.5),
                          np.hypot(30 - 12.5, 30 - 12.5), np.hypot(30 - 41.5, 30 - 10.5)])
    r_charge = -d_station / (np.sqrt(2) * L)
    np.testing.assert_allclose(terms.r_charge[0], r_charge)
    # Active UAV 0 with ε = 0: r = r_charge · r_energy.
    assert r[0, 0] == pytest.approx(r_charge[0] * terms.r_energy[0, 0])
    # Drained UAVs 1 and 3: r = r_charge − 1.
    assert r[0, 1] == pytest.approx(r_charge[1] - 1.0)
    assert r[0, 3] == pytest.approx(r_charge[3] - 1.0)
    # Next step UAV 0 is drained too.
    _, r2, _, _, info2 = env.step(np.array([[0, 0, 0, 0]]))
    assert r2[0, 0] == pytest.approx(env.last_terms.r_charge[0, 0] - 1.0)
    # PoI 0 is now covered by UAV 2 alone (drained UAV 0 no longer shares it).
    assert info2["covered"][0, 0]
    assert env.last_terms.r_self[0, 2] == pytest.approx(0.4 * 3.0)


def test_drained_uav_recharges_at_station(helpers):
    uav_xy = [[30.5, 30.0], [10.5, 10.5], [20.5, 20.5], [5.5, 40.5]]
    cfg, env = _tiny_scene(helpers, [0.0, 1.0, 1.0, 1.0], uav_xy,
                           pois=np.array([[30.0, 31.0], [40.0, 10.0]]))
    _, r, _, _, info = env.step(np.zeros((1, 4), dtype=np.int64))
    assert info["charging"][0, 0]
    assert info["battery"][0, 0] == 1.0
    assert not info["covered"][0, 0]                  # inactive this step: PoI 0 not sensed
    L = cfg.env.map_size
    assert r[0, 0] == pytest.approx(-0.5 / (np.sqrt(2) * L) + 2.0 - 1.0)
    # From the next step on it is active again and senses PoI 0.
    _, _, _, _, info2 = env.step(np.zeros((1, 4), dtype=np.int64))
    assert info2["covered"][0, 0]


def test_collision_costs_hover_energy(helpers):
    """A collision sets v' = 0, so the step is charged at e(0) (hover)."""
    uav_xy = [[20.5, 20.5], [10.5, 10.5], [40.5, 40.5], [5.5, 40.5]]
    uav_v = [[1.2, 0.0], [1.2, 0.0], [0, 0], [0, 0]]
    cfg, env = _tiny_scene(helpers, [1.0] * 4, uav_xy, uav_v, obstacles=[(21, 20)])
    _, r, _, _, info = env.step(np.array([[9, 9, 0, 0]]))
    e_hover = float(physics.step_energy(_energy_cfg(), np.asarray(0.0)))
    e_full = float(physics.step_energy(_energy_cfg(), np.asarray(10.0)))
    np.testing.assert_array_equal(info["collision"][0], [True, False, False, False])
    np.testing.assert_allclose(info["energy"][0, :2], [e_hover, e_full])
    np.testing.assert_array_equal(env.state.uav_v[0, 0], [0.0, 0.0])
    np.testing.assert_array_equal(env.state.uav_xy[0, 0], [20.5, 20.5])


def test_steady_cruise_energy_end_to_end_at_tiny_scale(helpers):
    """At scale 0.3 a UAV at the half-thrust steady speed (0.6 cells/step) pays e(5 m/s)."""
    uav_xy = [[20.5, 20.5], [10.5, 10.5], [40.5, 40.5], [5.5, 40.5]]
    uav_v = [[0.6, 0.0], [0.0, 1.2], [0, 0], [0, 0]]
    cfg, env = _tiny_scene(helpers, [1.0] * 4, uav_xy, uav_v)
    _, _, _, _, info = env.step(np.array([[1, 11, 0, 0]]))
    np.testing.assert_allclose(env.state.uav_v[0, :2], [[0.6, 0.0], [0.0, 1.2]], atol=1e-12)
    assert info["energy"][0, 0] == pytest.approx(0.6332, abs=2e-4)
    assert info["energy"][0, 1] == pytest.approx(0.8158, abs=2e-4)
    np.testing.assert_allclose(env.last_terms.r_energy[0], 1.0 / info["energy"][0])
