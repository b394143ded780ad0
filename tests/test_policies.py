"""Reference policies: valid actions, honest behaviour, greedy beats random."""

from dataclasses import replace

import numpy as np

import sagmcs
from sagmcs.config import load_config
from sagmcs.env.observe import State
from sagmcs.policies import GreedyPolicy, RandomPolicy, make_policy
from sagmcs.rollout import evaluate_policy


def test_actions_are_valid_for_both_policies():
    env = sagmcs.make_env("small", num_envs=3, seed=0)
    obs, info = env.reset()
    for name in ("random", "greedy"):
        a = make_policy(name, env, seed=1).act(obs, info)
        assert a.shape == (3, env.num_agents) and a.dtype.kind == "i"
        assert a.min() >= 0 and a.max() <= 16


def test_greedy_uses_half_thrust_or_hover_only():
    env = sagmcs.make_env("small", num_envs=2, seed=3)
    obs, info = env.reset()
    policy = GreedyPolicy(env)
    for _ in range(20):
        a = policy.act(obs, info)
        assert a.max() <= 8
        obs, *_ , info = env.step(a)


def _force_state(env, xy, battery):
    s = env.state
    env._state = State(uav_xy=np.asarray(xy, float), uav_v=np.zeros_like(s.uav_v),
                       battery=np.asarray(battery, float), sat_cell=s.sat_cell, t=s.t)


def _station_distance(env):
    diff = env.state.uav_xy[0][:, None, :] - env.world.station_xy[0][None, :, :]
    return np.linalg.norm(diff, axis=-1).min(1)


def test_greedy_returns_to_station_when_low():
    env = sagmcs.make_env("small", num_envs=1, seed=5)
    obs, info = env.reset()
    _force_state(env, env.state.uav_xy, np.full((1, env.num_agents), 0.2))
    before = _station_distance(env)
    charged = np.zeros(env.num_agents, bool)
    for _ in range(5):
        obs, _, _, _, info = env.step(GreedyPolicy(env).act(obs, info))
        charged |= info["charging"][0]
    closer = (_station_distance(env) < before - 1.0) | charged
    assert closer.mean() >= 0.8


def test_greedy_spreads_over_pois_and_beats_random_on_cfe():
    cfg = load_config("small")
    greedy = evaluate_policy(cfg, lambda env: GreedyPolicy(env), episodes=6, seed=11)
    rand = evaluate_policy(cfg, lambda env: RandomPolicy(env, seed=0), episodes=6, seed=11)
    assert greedy["cfe"].mean() > 2 * rand["cfe"].mean()
    assert greedy["coverage"].mean() > rand["coverage"].mean()


def test_evaluate_policy_batches_and_seeds():
    cfg = load_config("tiny")
    a = evaluate_policy(cfg, lambda env: RandomPolicy(env, seed=0), episodes=5, seed=2)
    b = evaluate_policy(cfg, lambda env: RandomPolicy(env, seed=0), episodes=5, seed=2)
    assert all(np.array_equal(a[k], b[k]) for k in a) and a["cfe"].shape == (5,)
    c = evaluate_policy(replace(cfg), lambda env: RandomPolicy(env, seed=0), episodes=5, seed=2,
                        dropout=1.0)
    assert c["cfe"].shape == (5,)
