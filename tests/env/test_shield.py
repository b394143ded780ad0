"""The action shield: from the agent's own observation it predicts exactly which moves the env
would block, and masking removes those actions from values, samples and exploration."""

import numpy as np
import pytest
import torch

from sagmcs.config import load_config
from sagmcs.env.batched import SagMcsEnv
from sagmcs.env.physics import NUM_ACTIONS, move
from sagmcs.env.shield import BLOCKED_Q, allowed_actions, mask_blocked
from sagmcs.learning import losses, schedules


def _true_collisions(env: SagMcsEnv) -> np.ndarray:
    """(E, U, 17): whether each action would collide, from the env's true state and world."""
    st = env.state
    E, U = st.battery.shape
    acts = np.broadcast_to(np.arange(NUM_ACTIONS), (E, U, NUM_ACTIONS))
    rep = lambda a: np.repeat(a[:, :, None], NUM_ACTIONS, 2)  # noqa: E731
    return move(env.cfg, env.world.obstacle_grid, rep(st.uav_xy), rep(st.uav_v), acts)[2]


@pytest.mark.parametrize("preset,overrides", [("tiny", []), ("small", []),
                                              ("small", ["env.scale=1.0"])])
def test_the_shield_agrees_with_the_envs_collisions_on_random_flights(preset, overrides):
    cfg = load_config(preset, overrides)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=6, seed=0)
    obs, info = env.reset(seed=5)
    rng = np.random.default_rng(0)
    checked = blocked = 0
    for t in range(120):
        hit = _true_collisions(env)
        allowed = allowed_actions(cfg.env, obs)
        every = hit.all(-1)
        np.testing.assert_array_equal(allowed[~every], ~hit[~every])
        assert allowed[every].all()                      # nothing is safe: nothing is removed
        checked += hit.size
        blocked += hit[~every].sum()
        obs, _, term, trunc, info = env.step(rng.integers(0, NUM_ACTIONS, (6, cfg.env.num_uavs)))
        if term.any() or trunc.any():
            obs, info = env.reset(seed=100 + t)
    assert blocked > 200                                 # the flights did meet walls and obstacles


def test_a_uav_at_the_map_edge_may_not_thrust_off_it():
    cfg = load_config("tiny")
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=1, seed=0)
    obs, _ = env.reset(seed=1)
    own = obs["self"].copy()
    own[0, 0, 0:2] = 0.1 / cfg.env.map_size             # near the corner of cell (0, 0)
    own[0, 0, 2:4] = 0.0
    local = obs["local"].copy()
    R = local.shape[-1] // 2
    local[0, 0, 1] = 0.0
    local[0, 0, 1, :R, :] = 1.0                           # x < 0 is off the map
    local[0, 0, 1, :, :R] = 1.0                           # y < 0 too
    allowed = allowed_actions(cfg.env, {"local": local, "self": own})[0, 0]
    # from rest a move is a_max/2 (full thrust) or a_max/4 (half) long: at angle kπ/4, k = 0
    # (+x) and 2 (+y) stay on the map, 4 (−x) and 6 (−y) leave it
    assert cfg.env.accel / 4 > 0.1
    assert allowed[0] and allowed[1] and allowed[3] and allowed[9] and allowed[11]
    assert not allowed[13] and not allowed[15] and not allowed[5] and not allowed[7]


def test_masking_removes_blocked_actions_from_values_and_samples():
    q = torch.tensor([[1.0, 5.0, 3.0]])
    allowed = np.array([[True, False, True]])
    masked = mask_blocked(q, allowed)
    assert masked[0, 1] == BLOCKED_Q and mask_blocked(q, None) is q
    v = losses.soft_value(masked, 0.5)
    assert torch.allclose(v, 0.5 * torch.logsumexp(torch.tensor([[1.0, 3.0]]) / 0.5, -1))
    assert torch.isfinite(losses.entropy(masked / 0.5)).all()
    rng = np.random.default_rng(0)
    probs = torch.softmax(masked, -1).double().numpy().repeat(2000, 0)
    allowed_rows = allowed.repeat(2000, 0)
    for eps in (0.0, 0.5, 1.0):
        a = schedules.sample_epsilon_multinomial(probs, eps, rng, allowed=allowed_rows)
        assert set(np.unique(a)) <= {0, 2}
        g = schedules.sample_epsilon_greedy(masked.numpy().repeat(2000, 0), eps, rng,
                                            allowed=allowed_rows)
        assert set(np.unique(g)) <= {0, 2} and (g == 2).any()


def test_exploration_is_uniform_over_allowed_actions_and_skips_a_blocked_guide():
    rng = np.random.default_rng(1)
    allowed = np.zeros((4000, NUM_ACTIONS), bool)
    allowed[:, [0, 3, 9]] = True
    a = schedules._explore(np.zeros(4000, np.int64), NUM_ACTIONS, 1.0, rng, None, allowed)
    counts = np.bincount(a, minlength=NUM_ACTIONS)
    assert counts[[0, 3, 9]].sum() == 4000 and counts[[0, 3, 9]].min() > 1100
    guide = np.where(np.arange(4000) % 2 == 0, 9, 10)    # 9 allowed, 10 blocked
    a = schedules._explore(np.zeros(4000, np.int64), NUM_ACTIONS, 1.0, rng, guide, allowed)
    assert (a[::2] == 9).all() and set(np.unique(a[1::2])) <= {0, 3, 9}


# ------------------------------------------------------------ the shield in acting and learning

@pytest.mark.parametrize("kind", ["ms_sdrgn", "dqn", "maac"])
def test_a_shielded_actor_collides_only_where_nothing_is_safe(kind):
    from sagmcs.learning.actor import NetworkActor
    from sagmcs.models import build_model
    collisions = {}
    for shield in (False, True):
        cfg = load_config("tiny", [f"model.kind={kind}", f"model.action_shield={str(shield).lower()}"])
        torch.manual_seed(0)
        actor = NetworkActor(cfg, build_model(cfg.model, cfg.env), seed=0)
        actor.epsilon = 0.5                                  # exploration and the network's choice
        env = SagMcsEnv(cfg.env, cfg.reward, num_envs=32, seed=0)
        obs, info = env.reset(seed=3)
        hits = unavoidable = 0
        for _ in range(cfg.env.episode_length):
            unavoidable += _true_collisions(env).all(-1).sum()
            obs, _, _, _, info = env.step(actor.act(obs, info))
            hits += info["collision"].sum()
        collisions[shield] = (hits, unavoidable)
    assert collisions[False][0] > 10                         # unshielded, it flies into things
    assert collisions[True][0] <= collisions[True][1]


def _random_flight_batch(cfg, size: int):
    from sagmcs.models import recurrent_size
    from sagmcs.replay import CompactReplay, EpisodeCollector
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=4, seed=0)
    H = recurrent_size(cfg.model)
    _, info = env.reset(seed=1)
    col = EpisodeCollector(env, H)
    hidden = np.zeros((4, cfg.env.num_uavs, H), np.float32) if H else None
    col.start(info, hidden)
    rng = np.random.default_rng(0)
    for _ in range(cfg.env.episode_length):
        a = rng.integers(0, NUM_ACTIONS, (4, cfg.env.num_uavs))
        _, r, _, _, info = env.step(a)
        col.add(a, r, info, hidden)
    replay = CompactReplay(cfg.env, 1000, H)
    for ep in col.finish(0):
        replay.add(ep)
    return replay.sample(size, rng)


@pytest.mark.parametrize("kind", ["ms_sdrgn", "dqn"])
def test_the_shielded_learner_bootstraps_only_from_allowed_actions(kind):
    import copy

    from sagmcs.learning.learner import make_learner
    results = {}
    for shield in (False, True):
        cfg = load_config("tiny", [f"model.kind={kind}", "learning.batch_size=64",
                                   f"model.action_shield={str(shield).lower()}"])
        batch = _random_flight_batch(cfg, 64)
        blocked = ~allowed_actions(cfg.env, batch["next_obs"])
        assert blocked.any()
        torch.manual_seed(0)
        learner = make_learner(cfg)
        twin = copy.deepcopy(learner)
        next_q = learner.target_values(batch)
        poisoned = next_q.clone()
        poisoned[torch.from_numpy(blocked)] = 1e3           # a blocked action's value, made huge
        learner.update(batch, next_q=next_q)
        twin.update(batch, next_q=poisoned)
        results[shield] = max((a - b).abs().max().item() for a, b in
                              zip(learner.model.parameters(), twin.model.parameters()))
    assert results[True] == 0.0                              # blocked actions are not bootstrapped
    assert results[False] > 0.0                              # without the shield they are
