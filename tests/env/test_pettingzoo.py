"""The PettingZoo ParallelEnv adapter (DESIGN §1.8)."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

import sagmcs
from sagmcs.env.metrics import DIAGNOSTIC_NAMES
from sagmcs.env.pettingzoo_env import SagMcsParallelEnv

import pettingzoo.test as pettingzoo_test  # noqa: E402


def _episode_length(env: SagMcsParallelEnv) -> int:
    return env.config.env.episode_length


@pytest.mark.parametrize("preset", ["tiny", "small"])
def test_parallel_api_test(preset):
    env = sagmcs.parallel_env(preset, seed=0)
    pettingzoo_test.parallel_api_test(env, num_cycles=_episode_length(env) + 5)


@pytest.mark.skipif(not hasattr(pettingzoo_test, "parallel_seed_test"),
                    reason="this pettingzoo has no parallel_seed_test")
def test_parallel_seed_test():
    pettingzoo_test.parallel_seed_test(lambda: sagmcs.parallel_env("tiny"), num_cycles=50)


def test_spaces_and_metadata():
    env = sagmcs.parallel_env("tiny")
    cfg = env.config.env
    U, S, Ls, C = cfg.num_uavs, cfg.window, cfg.satellite_size, cfg.num_stations
    assert env.possible_agents == [f"uav_{i}" for i in range(U)]
    assert env.metadata["name"] == "sagmcs_v0"
    assert env.metadata["render_modes"] == ["rgb_array"]
    assert env.metadata["is_parallelizable"] is True
    for a in env.possible_agents:
        space = env.observation_space(a)
        assert space is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        assert isinstance(space, spaces.Dict)
        assert space["local"].shape == (3, S, S) and space["local"].dtype == np.float32
        assert space["global"].shape == (3, Ls, Ls) and space["global"].dtype == np.float32
        assert space["self"].shape == (5 + 2 * C,) and space["self"].dtype == np.float32
        assert env.action_space(a) == spaces.Discrete(17)
    assert env.observation_space("uav_0") is not env.observation_space("uav_1")


def test_observations_match_batched_env():
    seed = 7
    penv = sagmcs.parallel_env("tiny", seed=seed)
    benv = sagmcs.make_env("tiny", num_envs=1, seed=seed)
    pobs, pinfo = penv.reset()
    bobs, binfo = benv.reset()
    rng = np.random.default_rng(0)
    U = benv.num_agents

    def check(pobs, bobs, pinfo, binfo):
        gv = sagmcs.global_view(bobs)
        for i, a in enumerate(penv.possible_agents):
            np.testing.assert_array_equal(pobs[a]["local"], bobs["local"][0, i])
            np.testing.assert_array_equal(pobs[a]["global"], gv[0, i])
            np.testing.assert_array_equal(pobs[a]["self"], bobs["self"][0, i])
            assert pobs[a]["local"].dtype == np.float32
            np.testing.assert_array_equal(pinfo[a]["adjacency"], binfo["adjacency"][0, i])
            assert pinfo[a]["adjacency"].dtype == bool and pinfo[a]["adjacency"].shape == (U,)
            assert pinfo[a]["battery"] == binfo["battery"][0, i]
            assert pinfo[a]["energy"] == binfo["energy"][0, i]
            assert pinfo[a]["collision"] == bool(binfo["collision"][0, i])
            assert pinfo[a]["charging"] == bool(binfo["charging"][0, i])
            assert pinfo[a]["covered_pois"] == int(binfo["covered"][0].sum())

    check(pobs, bobs, pinfo, binfo)
    for _ in range(_episode_length(penv)):
        acts = rng.integers(0, 17, size=U)
        pobs, prew, pterm, ptrunc, pinfo = penv.step({a: int(acts[i])
                                                      for i, a in enumerate(penv.possible_agents)})
        bobs, brew, bterm, btrunc, binfo = benv.step(acts[None])
        check(pobs, bobs, pinfo, binfo)
        for i, a in enumerate(penv.possible_agents):
            assert type(prew[a]) is float and prew[a] == brew[0, i]
            assert type(pterm[a]) is bool and pterm[a] == bool(bterm[0])
            assert type(ptrunc[a]) is bool and ptrunc[a] == bool(btrunc[0])
    assert btrunc[0]
    for a in penv.possible_agents:
        assert pinfo[a]["final_metrics"] == {k: float(v[0]) for k, v in binfo["final_metrics"].items()}


def test_reset_seed_is_deterministic():
    env = sagmcs.parallel_env("tiny")
    o1, _ = env.reset(seed=3)
    env.step({a: 5 for a in env.agents})
    o2, _ = env.reset(seed=3)
    for a in env.possible_agents:
        for k in ("local", "global", "self"):
            np.testing.assert_array_equal(o1[a][k], o2[a][k])
    # The constructor seed gives the same first world as reset(seed).
    o3, _ = sagmcs.parallel_env("tiny", seed=3).reset()
    for a in env.possible_agents:
        np.testing.assert_array_equal(o1[a]["self"], o3[a]["self"])


def test_episode_ends_after_T_steps():
    env = sagmcs.parallel_env("tiny", seed=1)
    T = _episode_length(env)
    _, infos = env.reset()
    assert env.agents == env.possible_agents
    assert all("final_metrics" not in i for i in infos.values())
    for t in range(1, T + 1):
        obs, rew, term, trunc, infos = env.step({a: 0 for a in env.agents})
        assert set(obs) == set(rew) == set(term) == set(trunc) == set(infos) == set(env.possible_agents)
        assert not any(term.values())
        if t < T:
            assert not any(trunc.values())
            assert env.agents == env.possible_agents
            assert all("final_metrics" not in i for i in infos.values())
    assert all(trunc.values())
    assert env.agents == []
    for a in env.possible_agents:
        fm = infos[a]["final_metrics"]
        assert set(fm) == {"reward", "cfe", "coverage", "fairness", "energy", *DIAGNOSTIC_NAMES}
        assert all(type(v) is float for v in fm.values())
    with pytest.raises(ValueError):
        env.step({})
    env.reset()
    assert env.agents == env.possible_agents


@pytest.mark.parametrize("preset", ["tiny", "small"])
def test_observations_stay_in_their_spaces(preset):
    """Random flight plus long runs into the walls at full thrust (speed-limit and map-edge cases)."""
    env = sagmcs.parallel_env(preset, seed=2)
    rng = np.random.default_rng(1)
    for episode in range(3):
        obs, _ = env.reset()
        direction = rng.integers(9, 17, size=len(env.possible_agents))
        while True:
            for a in env.possible_agents:
                assert env.observation_space(a).contains(obs[a]), (a, obs[a]["self"])
                s = obs[a]["self"]
                assert 0.0 <= s[0] <= 1.0 and 0.0 <= s[1] <= 1.0
                assert 0.0 <= s[4] <= 1.0
            if not env.agents:
                break
            if episode == 0:
                acts = {a: int(rng.integers(17)) for a in env.agents}
            else:
                acts = {a: int(direction[i]) for i, a in enumerate(env.agents)}
            obs, *_ = env.step(acts)


def test_bad_action_dicts_raise():
    env = sagmcs.parallel_env("tiny", seed=0)
    with pytest.raises(ValueError):
        env.step({a: 0 for a in env.possible_agents})      # before reset
    env.reset()
    full = {a: 0 for a in env.agents}
    missing = dict(full)
    del missing["uav_1"]
    with pytest.raises(ValueError, match="uav_1"):
        env.step(missing)
    with pytest.raises(ValueError, match="uav_99"):
        env.step({**full, "uav_99": 0})
    with pytest.raises(ValueError, match="uav_0"):
        env.step({**full, "uav_0": 17})
    with pytest.raises(ValueError, match="uav_0"):
        env.step({**full, "uav_0": 1.5})
    with pytest.raises(ValueError):
        env.step([0] * len(env.agents))
    # The failed calls did not advance the episode.
    assert env.batched_env.state.t == 0
    env.step({a: np.int64(3) for a in env.agents})
    assert env.batched_env.state.t == 1


def test_render_mode_validation():
    with pytest.raises(ValueError):
        sagmcs.parallel_env("tiny", render_mode="human")
    env = sagmcs.parallel_env("tiny")
    env.reset(seed=0)
    assert env.render() is None       # no render_mode: warn and return nothing
    env.close()


def test_render_rgb_array():
    env = sagmcs.parallel_env("tiny", seed=0, render_mode="rgb_array")
    env.reset()
    env.step({a: 1 for a in env.agents})
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.ndim == 3 and frame.shape[2] in (3, 4)
    assert frame.dtype == np.uint8


def test_two_envs_same_seed_same_episode():
    """pettingzoo's parallel_seed_test stops after one step (it calls any() on a dict of agent
    names), so check a whole episode here."""
    from gymnasium.utils.env_checker import data_equivalence

    e1, e2 = sagmcs.parallel_env("tiny"), sagmcs.parallel_env("tiny")
    r1, r2 = e1.reset(seed=11), e2.reset(seed=11)
    assert data_equivalence(r1, r2)
    rng = np.random.default_rng(5)
    while e1.agents:
        acts = {a: int(rng.integers(17)) for a in e1.agents}
        assert data_equivalence(e1.step(acts), e2.step(dict(acts)))
    assert e2.agents == []
