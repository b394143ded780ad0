"""Flight dynamics, collisions and communication (DESIGN §1.2, §1.4) on hand-built scenes.

Implementation choices checked here (documented, not all spelled out in DESIGN):
- ``integrate`` returns (v', displacement) with displacement = (v + v')/2 (dt = 1);
- ``move`` undoes a step whose end point *or* midpoint is blocked: the UAV keeps x, v' = 0, flag set;
- a point is blocked when any coordinate is < 0 or >= L, or its floor cell is an obstacle;
- ``adjacency`` reads the dropout draws ``keep`` above the diagonal only, so each undirected link
  drops once; distance <= R_comm is a link (boundary included); A(i, i) = 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from sagmcs.config import load_config
from sagmcs.env import physics
from sagmcs.env.physics import ACTION_DIRECTION, ACTION_THRUST, NUM_ACTIONS


def _cfg(preset="paper", *overrides):
    return load_config(preset, list(overrides)).env


# --------------------------------------------------------------------------- action table

def test_action_table_has_17_actions_hover_half_full():
    assert NUM_ACTIONS == 17
    assert ACTION_THRUST.shape == (17,) and ACTION_DIRECTION.shape == (17, 2)
    assert ACTION_THRUST[0] == 0.0
    np.testing.assert_array_equal(ACTION_DIRECTION[0], [0.0, 0.0])
    for k in range(8):
        theta = k * np.pi / 4
        for action, f in ((1 + k, 0.5), (9 + k, 1.0)):
            assert ACTION_THRUST[action] == f
            np.testing.assert_allclose(ACTION_DIRECTION[action], [np.cos(theta), np.sin(theta)],
                                       atol=1e-12)
    # Directions are unit vectors, and exact zeros where cos/sin vanish.
    np.testing.assert_allclose(np.linalg.norm(ACTION_DIRECTION[1:], axis=1), 1.0)
    np.testing.assert_array_equal(ACTION_DIRECTION[3], [0.0, 1.0])     # k = 2: θ = π/2
    np.testing.assert_array_equal(ACTION_DIRECTION[13], [-1.0, 0.0])   # k = 4: θ = π


@pytest.mark.parametrize("action", range(17))
def test_integrate_from_rest_each_action(action):
    cfg = _cfg()
    v = np.zeros((1, 1, 2))
    v_new, disp = physics.integrate(cfg, v, np.array([[action]]))
    f = 0.0 if action == 0 else (0.5 if action <= 8 else 1.0)
    k = 0 if action == 0 else (action - 1) % 8
    expected = f * cfg.accel * np.array([np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)])
    np.testing.assert_allclose(v_new[0, 0], expected, atol=1e-12)
    np.testing.assert_allclose(disp[0, 0], 0.5 * expected, atol=1e-12)


def test_drag_and_uniform_acceleration_displacement():
    cfg = _cfg()                                   # a_max 2, k_drag 0.5, v_max 4
    v = np.array([[[3.0, -1.0], [0.0, 2.0]]])
    actions = np.array([[0, 11]])                  # hover; full thrust at π/2
    v_new, disp = physics.integrate(cfg, v, actions)
    np.testing.assert_allclose(v_new[0, 0], [1.5, -0.5])
    np.testing.assert_allclose(v_new[0, 1], [0.0, 1.0 + 2.0])
    np.testing.assert_allclose(disp, 0.5 * (v + v_new))


@pytest.mark.parametrize("preset", ["paper", "small", "tiny"])
@pytest.mark.parametrize("action,steady", [(1, 2.0), (9, 4.0), (2, 2.0), (10, 4.0), (16, 4.0),
                                           (5, 2.0)])
def test_steady_speeds_half_and_full_thrust(preset, action, steady):
    """Iterating one action from rest converges to 2·s (half) or 4·s (full) cells/step."""
    cfg = _cfg(preset)
    v = np.zeros((1, 1, 2))
    for _ in range(60):
        v, _ = physics.integrate(cfg, v, np.array([[action]]))
    speed = np.linalg.norm(v[0, 0])
    assert speed == pytest.approx(steady * cfg.scale, rel=1e-9)
    k = (action - 1) % 8
    np.testing.assert_allclose(v[0, 0] / speed, [np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)],
                               atol=1e-9)


def test_zero_thrust_decays_to_hover():
    cfg = _cfg()
    v = np.array([[[4.0, 0.0]]])
    speeds = []
    for _ in range(10):
        v, _ = physics.integrate(cfg, v, np.array([[0]]))
        speeds.append(np.linalg.norm(v))
    np.testing.assert_allclose(speeds, 4.0 * 0.5 ** np.arange(1, 11))
    assert speeds[5] < 0.1


def test_speed_clipped_to_v_max_keeping_direction():
    cfg = _cfg("paper", "env.drag=0.0")            # without drag the limit binds
    v = np.array([[[3.0, 0.0], [0.0, 4.0], [1.0, 0.0]]])
    actions = np.array([[9, 9, 9]])                # full thrust towards +x
    v_new, disp = physics.integrate(cfg, v, actions)
    np.testing.assert_allclose(v_new[0, 0], [4.0, 0.0])
    np.testing.assert_allclose(disp[0, 0], [3.5, 0.0])
    raw = np.array([2.0, 4.0])
    np.testing.assert_allclose(v_new[0, 1], 4.0 * raw / np.linalg.norm(raw))
    np.testing.assert_allclose(v_new[0, 2], [3.0, 0.0])           # under the limit: untouched
    assert np.all(np.linalg.norm(v_new, axis=-1) <= cfg.speed_limit + 1e-12)


def test_speed_clip_scales_with_preset():
    cfg = _cfg("tiny", "env.drag=0.0")             # v_max = 4·0.3 = 1.2
    v_new, _ = physics.integrate(cfg, np.array([[[1.0, 0.0]]]), np.array([[9]]))
    np.testing.assert_allclose(v_new[0, 0], [1.2, 0.0])


# --------------------------------------------------------------------------- move and collision

def _grid(L, cells=()):
    g = np.zeros((1, L, L), dtype=bool)
    for i, j in cells:
        g[0, i, j] = True
    return g


def test_move_free_flight_is_x_plus_mean_velocity():
    cfg = _cfg()
    grid = _grid(cfg.map_size)
    xy = np.array([[[50.3, 60.7], [100.0, 100.0]]])
    v = np.array([[[1.0, 2.0], [-3.0, 0.5]]])
    actions = np.array([[9, 6]])
    v_new, disp = physics.integrate(cfg, v, actions)
    xy2, v2, col = physics.move(cfg, grid, xy, v, actions)
    np.testing.assert_allclose(xy2, xy + 0.5 * (v + v_new))
    np.testing.assert_allclose(v2, v_new)
    assert not col.any()


def test_collision_at_end_point_cell():
    cfg = _cfg()
    xy = np.array([[[50.5, 50.5]]])
    v = np.array([[[4.0, 0.0]]])                   # v' = 4 → displacement 4 → end at 54.5
    grid = _grid(cfg.map_size, [(54, 50)])
    xy2, v2, col = physics.move(cfg, grid, xy, v, np.array([[9]]))
    np.testing.assert_array_equal(xy2, xy)
    np.testing.assert_array_equal(v2, 0.0)
    assert col[0, 0]
    # The same move with the obstacle one cell further is free.
    grid = _grid(cfg.map_size, [(55, 50)])
    xy2, v2, col = physics.move(cfg, grid, xy, v, np.array([[9]]))
    np.testing.assert_allclose(xy2, [[[54.5, 50.5]]])
    assert not col.any()


def test_collision_at_midpoint_only():
    """Midpoint 52.5 lies in an obstacle cell, the end point 54.5 is free: still a collision."""
    cfg = _cfg()
    xy = np.array([[[50.5, 50.5]]])
    v = np.array([[[4.0, 0.0]]])
    grid = _grid(cfg.map_size, [(52, 50)])
    xy2, v2, col = physics.move(cfg, grid, xy, v, np.array([[9]]))
    np.testing.assert_array_equal(xy2, xy)
    np.testing.assert_array_equal(v2, 0.0)
    assert col[0, 0]


@pytest.mark.parametrize("xy,v,action", [
    ([0.5, 10.0], [-2.0, 0.0], 13),                # west across x = 0
    ([10.0, 0.2], [0.0, -1.0], 7),                 # south across y = 0 (half thrust 3π/2)
    ([199.5, 10.0], [2.0, 0.0], 9),                # east to x >= L
    ([10.0, 199.9], [0.0, 0.0], 11),               # north: v' = 2 → end 200.9
])
def test_leaving_the_map_is_a_collision(xy, v, action):
    cfg = _cfg()
    grid = _grid(cfg.map_size)
    xy_a, v_a = np.array([[xy]], float), np.array([[v]], float)
    xy2, v2, col = physics.move(cfg, grid, xy_a, v_a, np.array([[action]]))
    np.testing.assert_array_equal(xy2, xy_a)
    np.testing.assert_array_equal(v2, 0.0)
    assert col[0, 0]


def test_end_exactly_on_far_edge_is_outside():
    cfg = _cfg()
    L = cfg.map_size
    grid = _grid(L)
    xy = np.array([[[L - 1.0, 5.0]]])              # v' = 1 (half thrust) → end L - 0.5: free
    xy2, _, col = physics.move(cfg, grid, xy, np.zeros((1, 1, 2)), np.array([[1]]))
    assert not col.any() and xy2[0, 0, 0] == L - 0.5
    xy = np.array([[[L - 2.0, 5.0]]])              # v = 2 → v' = 2 → disp 2 → end exactly L
    _, _, col = physics.move(cfg, grid, xy, np.array([[[2.0, 0.0]]]), np.array([[1]]))
    assert col[0, 0]
    assert physics.blocked(grid, np.array([[[float(L), 5.0]]]))[0, 0]
    assert not physics.blocked(grid, np.array([[[np.nextafter(L, 0), 5.0]]]))[0, 0]


def test_blocked_points():
    L = 20
    grid = _grid(L, [(3, 4)])
    pts = np.array([[[3.0, 4.0], [3.999, 4.999], [4.0, 4.0], [2.999, 4.5], [-1e-9, 5.0],
                     [5.0, -0.5], [19.999, 19.999], [20.0, 0.0], [0.0, 0.0]]])
    np.testing.assert_array_equal(physics.blocked(grid, pts)[0],
                                  [True, True, False, False, True, True, False, True, False])


def test_move_is_per_env_and_per_uav():
    """E = 2 envs with different obstacles; the collision of one UAV leaves the others alone."""
    cfg = _cfg()
    L = cfg.map_size
    grid = np.zeros((2, L, L), dtype=bool)
    grid[0, 54, 50] = True
    xy = np.array([[[50.5, 50.5], [80.5, 80.5]], [[50.5, 50.5], [80.5, 80.5]]])
    v = np.array([[[4.0, 0.0], [4.0, 0.0]]] * 2)
    actions = np.full((2, 2), 9)
    xy2, v2, col = physics.move(cfg, grid, xy, v, actions)
    np.testing.assert_array_equal(col, [[True, False], [False, False]])
    np.testing.assert_array_equal(xy2[0, 0], xy[0, 0])
    np.testing.assert_allclose(xy2[0, 1], [84.5, 80.5])
    np.testing.assert_allclose(xy2[1, 0], [54.5, 50.5])
    np.testing.assert_array_equal(v2[0, 0], [0.0, 0.0])
    np.testing.assert_allclose(v2[1], [[4.0, 0.0], [4.0, 0.0]])


def test_move_accepts_candidate_axis():
    """The documented (E, U, n) form: n candidate actions per UAV evaluated at once."""
    cfg = _cfg()
    grid = _grid(cfg.map_size, [(54, 50)])
    xy = np.broadcast_to(np.array([50.5, 50.5]), (1, 1, 17, 2)).copy()
    v = np.broadcast_to(np.array([4.0, 0.0]), (1, 1, 17, 2)).copy()
    actions = np.arange(17).reshape(1, 1, 17)
    xy2, v2, col = physics.move(cfg, grid, xy, v, actions)
    for a in range(17):
        ref_xy, ref_v, ref_col = physics.move(cfg, grid, xy[:, :, a], v[:, :, a], actions[:, :, a])
        np.testing.assert_array_equal(xy2[:, :, a], ref_xy)
        np.testing.assert_array_equal(v2[:, :, a], ref_v)
        np.testing.assert_array_equal(col[:, :, a], ref_col)
    assert col[0, 0, 9] and not col[0, 0, 0]


# --------------------------------------------------------------------------- adjacency

def test_adjacency_radius_boundary_and_diagonal():
    R = 18.0
    xy = np.array([[[0.0, 0.0], [18.0, 0.0], [0.0, 18.0 + 1e-9], [10.0, 10.0]]])
    keep = np.ones((1, 4, 4), dtype=bool)
    A = physics.adjacency(xy, R, keep)
    d = np.linalg.norm(xy[0, :, None] - xy[0, None], axis=-1)
    np.testing.assert_array_equal(A[0], d <= R)
    assert A[0, 0, 1] and not A[0, 0, 2] and A[0, 0, 3]
    np.testing.assert_array_equal(np.diag(A[0]), True)


def test_adjacency_dropout_reads_upper_triangle_only():
    xy = np.zeros((1, 4, 2))                       # all within range
    keep = np.zeros((1, 4, 4), dtype=bool)
    keep[0, 0, 1] = True                           # upper: keeps link 0–1
    keep[0, 3, 2] = True                           # lower: ignored, link 2–3 dropped
    A = physics.adjacency(xy, 1.0, keep)
    expected = np.eye(4, dtype=bool)
    expected[0, 1] = expected[1, 0] = True
    np.testing.assert_array_equal(A[0], expected)
    np.testing.assert_array_equal(A, A.transpose(0, 2, 1))


def test_adjacency_all_dropped_is_identity_and_all_kept_is_distance():
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 60, (3, 7, 2))
    A0 = physics.adjacency(xy, 18.0, np.zeros((3, 7, 7), dtype=bool))
    np.testing.assert_array_equal(A0, np.broadcast_to(np.eye(7, dtype=bool), (3, 7, 7)))
    A1 = physics.adjacency(xy, 18.0, np.ones((3, 7, 7), dtype=bool))
    d = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
    np.testing.assert_array_equal(A1, d <= 18.0)
