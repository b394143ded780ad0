"""Shared helpers for the environment tests: configs, hand-built worlds and forced env states;
and, for every test, ``require_tool`` (an external executable: skip without it, fail under CI).

The helpers are exposed as session-scoped fixtures that return plain functions, so hypothesis
tests can use them without the function-scoped-fixture health check.
"""

from __future__ import annotations

import os
import shutil

# One compute thread per process (and per CLI subprocess): test timings and results must not
# depend on OpenMP spinning against whatever else runs on a 2-core machine.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

from sagmcs.config import load_config  # noqa: E402
from sagmcs.env.batched import SagMcsEnv
from sagmcs.env.metrics import MetricTracker
from sagmcs.env.observe import State, satellite_cells
from sagmcs.env.world import World, _local_rasters, _satellite_rasters


def require_tool(name: str, hint: str) -> str:
    """The path of the executable ``name``. Without it the calling test is skipped, except under
    CI (``CI=true``, which .ci/run sets): there a missing tool fails the test, so that the check
    it exists for cannot pass unseen."""
    path = shutil.which(name)
    if path is not None:
        return path
    message = f"{name} is not installed ({hint})"
    if os.environ.get("CI") == "true":
        pytest.fail(f"{message}; under CI (CI=true) it is required", pytrace=False)
    pytest.skip(message)


@pytest.fixture(name="require_tool", scope="session")
def require_tool_fixture():
    """:func:`require_tool`, for tests anywhere under tests/."""
    return require_tool


def config(preset: str = "tiny", **overrides):
    """A validated Config; ``overrides`` are ``section__field=value`` or ``field=value`` (env)."""
    items = []
    for key, value in overrides.items():
        path = key.replace("__", ".") if "__" in key else f"env.{key}"
        items.append(f"{path}={value}")
    return load_config(preset, items)


#: The paper's scale-1 radii. Hand-built scenes pin them so that they do not depend on how a
#: preset tunes its radii: on the tiny preset (s = 0.3, L = 60) they give R_cov = 3, R_obs = 4
#: (window 9), R_comm = 5.4 and R_charge = 1.5 cells.
PAPER_RADII = dict(coverage_radius=10.0, observation_radius=13.0, comm_radius=18.0,
                   charge_radius=5.0)


def scene_config(preset: str = "tiny", **overrides):
    """``config(preset)`` with the paper's radii (PAPER_RADII) unless overridden."""
    return config(preset, **{**PAPER_RADII, **overrides})


def build_world(env_cfg, poi_xy, poi_data, station_xy, grid) -> World:
    """A World from hand-made arrays. Each argument may be given for one env (no leading E axis)
    or for E envs; the rasters come from the same helpers the generator uses."""
    poi_xy = np.asarray(poi_xy, dtype=np.float64)
    if poi_xy.ndim == 2:
        poi_xy, poi_data = poi_xy[None], np.asarray(poi_data, dtype=np.float64)[None]
        station_xy, grid = np.asarray(station_xy, dtype=np.float64)[None], np.asarray(grid)[None]
    poi_data = np.asarray(poi_data, dtype=np.float64)
    station_xy = np.asarray(station_xy, dtype=np.float64)
    grid = np.asarray(grid, dtype=bool)
    L = env_cfg.map_size
    assert grid.shape[1:] == (L, L), (grid.shape, L)
    return World(poi_xy=poi_xy, poi_data=poi_data, station_xy=station_xy, obstacle_grid=grid,
                 local_static=_local_rasters(env_cfg, poi_xy, poi_data, grid),
                 satellite_static=_satellite_rasters(env_cfg, poi_xy, poi_data, grid))


def make_state(env_cfg, uav_xy, uav_v=None, battery=None, sat_cell=None, t=0) -> State:
    uav_xy = np.asarray(uav_xy, dtype=np.float64)
    if uav_xy.ndim == 2:
        uav_xy = uav_xy[None]
    E, U = uav_xy.shape[:2]
    uav_v = np.zeros((E, U, 2)) if uav_v is None else np.asarray(uav_v, np.float64).reshape(E, U, 2)
    battery = np.ones((E, U)) if battery is None else np.asarray(battery, np.float64).reshape(E, U)
    if sat_cell is None:
        sat_cell = satellite_cells(env_cfg, uav_xy)
    return State(uav_xy=uav_xy, uav_v=uav_v, battery=battery,
                 sat_cell=np.asarray(sat_cell, dtype=np.int64).reshape(E, U, 2), t=t)


def forced_env(cfg, world: World, state: State, seed: int = 0) -> SagMcsEnv:
    """A SagMcsEnv reset normally, then given a hand-made world and state (E and U must match
    the config's num_uavs and the world's batch)."""
    E, U = state.battery.shape
    assert U == cfg.env.num_uavs, (U, cfg.env.num_uavs)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=E, seed=seed)
    env.reset()
    env._world = world
    env._state = state
    env._tracker = MetricTracker(world.poi_data, U)   # metrics count from the forced state on
    return env


def empty_grid(env_cfg) -> np.ndarray:
    L = env_cfg.map_size
    return np.zeros((L, L), dtype=bool)

# ------------------------------------------------------------------ brute-force reference rasters

def ref_local(L, R, poi_xy, poi_data, grid, uav_xy):
    """(U, 3, S, S) for one env, by loops."""
    S = 2 * R + 1
    U = len(uav_xy)
    poi_cell = {}
    for (x, y), d in zip(poi_xy, poi_data):
        key = (int(np.floor(x)), int(np.floor(y)))
        poi_cell[key] = poi_cell.get(key, 0.0) + float(d)
    uav_cells = [(int(np.floor(x)), int(np.floor(y))) for x, y in uav_xy]
    out = np.zeros((U, 3, S, S))
    for u in range(U):
        cx, cy = uav_cells[u]
        for a in range(S):
            for b in range(S):
                if (a - R) ** 2 + (b - R) ** 2 > R * R:
                    continue
                i, j = cx - R + a, cy - R + b
                if not (0 <= i < L and 0 <= j < L):
                    out[u, 1, a, b] = 1.0
                    continue
                out[u, 0, a, b] = poi_cell.get((i, j), 0.0)
                out[u, 1, a, b] = 1.0 if grid[i][j] else 0.0
                for w in range(U):
                    if w != u and uav_cells[w] == (i, j):
                        out[u, 2, a, b] = 1.0
    return out


def ref_satellite(L, Ls, poi_xy, poi_data, grid, sat_cell):
    """(3, Ls, Ls) for one env, by loops over cells."""
    out = np.zeros((3, Ls, Ls))
    cells = np.zeros((Ls, Ls))
    obst = np.zeros((Ls, Ls))
    for i in range(L):
        for j in range(L):
            p, q = i * Ls // L, j * Ls // L
            cells[p, q] += 1
            obst[p, q] += 1 if grid[i][j] else 0
    for (x, y), d in zip(poi_xy, poi_data):
        i, j = int(np.floor(x)), int(np.floor(y))
        out[0, i * Ls // L, j * Ls // L] += d
    out[1] = obst / cells
    for p, q in sat_cell:
        out[2, p, q] += 1
    return out


def ref_block(L, Ls, xy):
    return [(int(np.floor(x)) * Ls // L, int(np.floor(y)) * Ls // L) for x, y in xy]


@pytest.fixture(scope="session")
def helpers():
    """Namespace of the helper functions above."""

    class H:
        pass

    h = H()
    h.config = config
    h.scene_config = scene_config
    h.build_world = build_world
    h.make_state = make_state
    h.forced_env = forced_env
    h.empty_grid = empty_grid
    h.ref_local = ref_local
    h.ref_satellite = ref_satellite
    h.ref_block = ref_block
    return h


#: Test files that start a real local Ray cluster (most of the suite's time).
RAY_CLUSTER_FILES = frozenset({
    "test_bench_soak.py", "test_bench_system.py", "test_chaos.py", "test_experiment.py",
    "test_launcher_cli.py", "test_learner_group.py", "test_listening_sockets.py",
    "test_ray_training.py"})
#: Those of :data:`RAY_CLUSTER_FILES` that run last, on the worker that has run the rest.
RAY_CLUSTER_LAST_FILES = frozenset({"test_bench_system.py", "test_experiment.py"})


def _place(item) -> tuple[str, int]:
    """(xdist group, rank in the run order) of a test."""
    name = item.path.name
    if name in RAY_CLUSTER_LAST_FILES:
        return "ray-cluster-last", 2
    if name in RAY_CLUSTER_FILES:
        return "ray-cluster", 0
    return item.nodeid.split("::")[0], 1


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(config, items):
    """`make test` runs on two xdist workers with ``--dist loadgroup --no-loadscope-reorder``,
    each group a unit that one worker runs, in the order of the collection: every module is a
    group (its module fixtures are built once); the files of :data:`RAY_CLUSTER_FILES` are two
    groups. The first is put first (after pytest-randomly's shuffle), so that one worker runs
    its Ray clusters one after another from the start while the other runs the modules without
    Ray; the second (:data:`RAY_CLUSTER_LAST_FILES`, about 1.5 minutes) is put last, so that the
    worker done with those modules takes it while the first group ends: two clusters at once
    only then. The split keeps the two workers' shares level: on the AVX2 EPYC, 2026-12-24, the
    first group's tests took 576 s, the modules without Ray 566 s and the second group 160 s
    while it held the soak and socket files too (738 s in all); moved to the first group, about
    650 s a worker. (One Ray group kept one worker busy 16 minutes of a 16-minute suite while the
    other was done with the rest after about 10, AVX512-BF16 EPYC, 2026-12-24; two Ray groups
    side by side from the start were measured too: 800 s against 885 s, with the chaos test 156 s
    instead of 118.)"""
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_place(item)[0]))
    items.sort(key=lambda item: _place(item)[1])     # stable
