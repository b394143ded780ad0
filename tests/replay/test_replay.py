"""Compact replay (DESIGN §4.3): observations rendered from stored states equal what the env
returned, ring overwrite, seeded sampling, the no-memory path, the byte budget and bad input."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from sagmcs.config import load_config
from sagmcs.env.batched import SagMcsEnv
from sagmcs.env.physics import NUM_ACTIONS
from sagmcs.replay import (CompactReplay, Episode, EpisodeCollector, Recent,
                           full_obs_bytes_per_step, pack_adjacency, uniform, unpack_adjacency)
from sagmcs.bench.replay import bench_replay

observe_mod = importlib.import_module("sagmcs.env.observe")
OBS_KEYS = ("local", "satellite", "satellite_cell", "self")


def run_episodes(preset, num_envs, hidden_size, seed, steps=None, hidden_dtype="float16",
                 hidden_scale=1.0):
    """Run one batch of episodes with random actions/hidden states; return the collected episodes
    and, per step, everything the env returned (obs, adjacency, reward) plus the hidden states."""
    cfg = load_config(preset)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=seed)
    rng = np.random.default_rng(seed + 1000)
    E, U, H = num_envs, cfg.env.num_uavs, hidden_size
    steps = cfg.env.episode_length if steps is None else steps

    def hid():
        return (rng.standard_normal((E, U, H)) * hidden_scale).astype(np.float32) if H else None

    col = EpisodeCollector(env, H, hidden_dtype=hidden_dtype)
    obs, info = env.reset()
    h = hid()
    col.start(info, h)
    rec = {"obs": [obs], "adj": [info["adjacency"].copy()], "hidden": [h], "actions": [],
           "rewards": []}
    for _ in range(steps):
        a = rng.integers(0, NUM_ACTIONS, (E, U))
        obs, r, term, trunc, info = env.step(a)
        h = hid()
        col.add(a, r, info, h)
        rec["obs"].append(obs)
        rec["adj"].append(info["adjacency"].copy())
        rec["hidden"].append(h)
        rec["actions"].append(a)
        rec["rewards"].append(r)
    return cfg, col.finish(weights_version=seed), rec


def check_batch(batch, records, hidden_dtype="float16"):
    """records: list indexed by episode_id of (record, env index). Compares every sample exactly."""
    B = len(batch["t"])
    assert batch["done"].shape == (B,) and batch["done"].dtype == bool and not batch["done"].any()
    assert batch["actions"].dtype == np.int64 and batch["rewards"].dtype == np.float32
    assert batch["weights_version"].dtype == np.int64
    assert batch["obs"]["satellite_cell"].dtype == np.int64
    assert batch["adjacency"].dtype == bool
    for i in range(B):
        rec, e, version = records[int(batch["episode_id"][i])]
        t = int(batch["t"][i])
        for key in OBS_KEYS:
            assert np.array_equal(batch["obs"][key][i], rec["obs"][t][key][e]), (key, i, t)
            assert np.array_equal(batch["next_obs"][key][i], rec["obs"][t + 1][key][e]), (key, i, t)
            assert batch["obs"][key].dtype == rec["obs"][t][key].dtype
        assert np.array_equal(batch["adjacency"][i], rec["adj"][t][e])
        assert np.array_equal(batch["next_adjacency"][i], rec["adj"][t + 1][e])
        assert np.array_equal(batch["actions"][i], rec["actions"][t][e])
        assert np.array_equal(batch["rewards"][i], rec["rewards"][t][e].astype(np.float32))
        assert batch["weights_version"][i] == version
        if rec["hidden"][0] is None:
            assert batch["hidden"] is None and batch["next_hidden"] is None
        else:
            cast = lambda x: x.astype(hidden_dtype).astype(np.float32)  # noqa: E731
            assert batch["hidden"].dtype == np.float32
            assert np.array_equal(batch["hidden"][i], cast(rec["hidden"][t][e]))
            assert np.array_equal(batch["next_hidden"][i], cast(rec["hidden"][t + 1][e]))


def all_rows(replay):
    """Every live transition, oldest first (private helper: sampling covers rows only by chance)."""
    return replay._gather((replay._head + np.arange(len(replay))) % replay.capacity)


# --------------------------------------------------------------------------- round trip

@pytest.mark.parametrize("preset,num_envs,hidden_size,hidden_dtype", [
    ("tiny", 3, 8, "float16"), ("tiny", 2, 5, "float32"), ("small", 2, 16, "float16")])
def test_round_trip_matches_env(preset, num_envs, hidden_size, hidden_dtype):
    records = []
    replay = None
    for seed in (1, 2):   # two batches: several worlds in the pool
        cfg, episodes, rec = run_episodes(preset, num_envs, hidden_size, seed, hidden_dtype=hidden_dtype)
        if replay is None:
            replay = CompactReplay(cfg.env, 10_000, hidden_size, seed=0, hidden_dtype=hidden_dtype)
        for e, ep in enumerate(episodes):
            assert ep.num_steps == cfg.env.episode_length and ep.weights_version == seed
            assert ep.hidden.dtype == np.dtype(hidden_dtype)
            assert np.array_equal(ep.adjacency_matrix(), np.stack([a[e] for a in rec["adj"]]))
            replay.add(ep)
            records.append((rec, e, seed))
    T = cfg.env.episode_length
    assert len(replay) == 2 * num_envs * T and replay.num_episodes == 2 * num_envs
    batch = all_rows(replay)
    assert np.array_equal(batch["t"], np.tile(np.arange(T), 2 * num_envs))
    check_batch(batch, records, hidden_dtype)
    sampled = replay.sample(64)
    assert sampled["obs"]["local"].shape == (64, cfg.env.num_uavs, 3, cfg.env.window, cfg.env.window)
    check_batch(sampled, records, hidden_dtype)


def test_early_finish_chunk_round_trip():
    cfg, episodes, rec = run_episodes("tiny", 2, 4, seed=7, steps=9)
    replay = CompactReplay(cfg.env, 100, 4)
    for ep in episodes:
        assert ep.num_steps == 9 and ep.uav_xy.shape[0] == 10
        replay.add(ep)
    check_batch(all_rows(replay), [(rec, 0, 7), (rec, 1, 7)])


# --------------------------------------------------------------------------- ring

def test_ring_overwrite_evicts_oldest_and_wraps():
    T = 40                                          # tiny episode length
    records, replay = [], None
    for seed in range(4):                           # 4 batches × 2 envs = 8 episodes of 40 steps
        cfg, episodes, rec = run_episodes("tiny", 2, 3, seed=10 + seed)
        replay = replay or CompactReplay(cfg.env, 100, 3, seed=0)
        for e, ep in enumerate(episodes):
            replay.add(ep)
            records.append((rec, e, 10 + seed))
            assert len(replay) <= 100
    assert replay.episodes_added == 8 and replay.steps_added == 8 * T
    assert len(replay) == 80 and replay.num_episodes == 2
    batch = all_rows(replay)
    assert set(batch["episode_id"].tolist()) == {6, 7}   # only the two newest are live
    check_batch(batch, records)                           # including an episode split by the wrap
    ids = replay.sample(80, rng=np.random.default_rng(0))["episode_id"]
    assert set(ids.tolist()) <= {6, 7}


def test_ring_with_uneven_chunks_reuses_slots():
    cfg = load_config("tiny")
    replay = CompactReplay(cfg.env, 25, 0)
    records = []
    for i, steps in enumerate([9, 3, 12, 1, 7, 9, 4]):
        _, episodes, rec = run_episodes("tiny", 1, 0, seed=30 + i, steps=steps)
        replay.add(episodes[0])
        records.append((rec, 0, 30 + i))
        assert len(replay) <= 25
    # newest first until the capacity: 4 + 9 + 7 + 1 = 21 (adding 12 more would exceed 25)
    assert len(replay) == 21 and replay.num_episodes == 4
    check_batch(all_rows(replay), records)
    assert replay._num_slots <= 8


def test_episode_longer_than_capacity_raises():
    cfg, episodes, _ = run_episodes("tiny", 1, 0, seed=3)
    replay = CompactReplay(cfg.env, 39, 0)
    with pytest.raises(ValueError, match="capacity"):
        replay.add(episodes[0])


# --------------------------------------------------------------------------- sampling

def test_seeded_sampling_is_reproducible():
    cfg, episodes, _ = run_episodes("tiny", 2, 4, seed=5)

    def make(seed):
        r = CompactReplay(cfg.env, 1000, 4, seed=seed)
        for ep in episodes:
            r.add(ep)
        return r

    a, b = make(3), make(3)
    x, y = a.sample(16), b.sample(16)
    assert np.array_equal(x["episode_id"], y["episode_id"]) and np.array_equal(x["t"], y["t"])
    assert np.array_equal(x["obs"]["local"], y["obs"]["local"])
    r1 = a.sample(16, rng=np.random.default_rng(11))
    r2 = a.sample(16, rng=np.random.default_rng(11))
    r3 = a.sample(16, rng=11)
    for key in ("t", "episode_id", "actions", "rewards", "hidden", "next_hidden"):
        assert np.array_equal(r1[key], r2[key]) and np.array_equal(r1[key], r3[key])
    for key in OBS_KEYS:
        assert np.array_equal(r1["next_obs"][key], r2["next_obs"][key])
    assert not np.array_equal(a.sample(16)["t"], a.sample(16)["t"])  # own generator advances


def test_a_sampler_picks_the_rows_and_is_checked():
    """sample() renders exactly the live offsets a sampler returns (0 = the oldest transition);
    Recent draws only from the newest window; a bad sampler output is one clear error."""
    cfg, episodes, _ = run_episodes("tiny", 2, 4, seed=5)
    T = cfg.env.episode_length
    replay = CompactReplay(cfg.env, 1000, 4, seed=0)
    for ep in episodes:
        replay.add(ep)
    everything = all_rows(replay)
    picked = np.array([0, 1, T, 2 * T - 1, 5])
    batch = replay.sample(5, sampler=lambda live, n, rng: picked)
    for key in ("episode_id", "t", "actions", "rewards"):
        assert np.array_equal(batch[key], everything[key][picked]), key
    assert np.array_equal(batch["obs"]["local"], everything["obs"]["local"][picked])

    newest = replay.sample(60, rng=1, sampler=Recent(T))            # the second episode only
    assert set(newest["episode_id"]) == {everything["episode_id"][-1]}
    assert Recent(10 ** 6)(len(replay), 50, np.random.default_rng(0)).max() < len(replay)
    default = replay.sample(64, rng=3)
    assert np.array_equal(default["t"], replay.sample(64, rng=3, sampler=uniform)["t"])
    with pytest.raises(ValueError, match=r"sampler: expected 4 integer offsets in \[0, "):
        replay.sample(4, sampler=lambda live, n, rng: np.full(n, live))
    with pytest.raises(ValueError, match="sampler: expected 4 integer offsets"):
        replay.sample(4, sampler=lambda live, n, rng: np.zeros(n, np.float64))
    with pytest.raises(ValueError, match="window"):
        Recent(0)


def test_stats_count_what_was_added_and_what_is_live():
    cfg, episodes, _ = run_episodes("tiny", 2, 4, seed=5)
    T = cfg.env.episode_length
    replay = CompactReplay(cfg.env, T + T // 2, 4)         # room for one episode and a half
    assert replay.stats() == {"steps": 0, "episodes": 0, "capacity_steps": T + T // 2,
                              "episodes_added": 0, "steps_added": 0, "nbytes": replay.nbytes(),
                              "stored_nbytes": 0}
    for ep in episodes:
        replay.add(ep)
    stats = replay.stats()
    assert stats["episodes_added"] == 2 and stats["steps_added"] == 2 * T
    assert stats["steps"] == T and stats["episodes"] == 1            # the first was evicted
    assert stats["stored_nbytes"] == replay.stored_nbytes() > 0
    assert stats["nbytes"] == replay.nbytes() >= stats["stored_nbytes"]


def test_no_hidden_state_path():
    cfg, episodes, rec = run_episodes("tiny", 2, 0, seed=4)
    assert all(ep.hidden is None and ep.hidden_size == 0 for ep in episodes)
    replay = CompactReplay(cfg.env, 1000, 0)
    for ep in episodes:
        replay.add(ep)
    batch = replay.sample(32)
    assert batch["hidden"] is None and batch["next_hidden"] is None
    check_batch(batch, [(rec, 0, 4), (rec, 1, 4)])
    assert "hidden" not in replay._rows


def test_observe_env_index_matches_per_world_observe():
    cfg = load_config("tiny")
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=3, seed=0)
    obs, _ = env.reset()
    same = observe_mod.observe(cfg.env, env.world, env.state, env_index=np.arange(3))
    for key in OBS_KEYS:
        assert np.array_equal(same[key], obs[key])
    # state e observed in world 2 - e: same as observing the reversed states with reversed worlds
    rev = observe_mod.observe(cfg.env, env.world, env.state, env_index=np.array([2, 1, 0]))
    s = env.state
    flip = observe_mod.State(s.uav_xy[::-1], s.uav_v[::-1], s.battery[::-1], s.sat_cell[::-1], s.t)
    ref = observe_mod.observe(cfg.env, env.world, flip)
    for key in OBS_KEYS:
        assert np.array_equal(rev[key], ref[key][::-1])
    with pytest.raises(ValueError, match="env_index"):
        observe_mod.observe(cfg.env, env.world, env.state, env_index=np.array([0, 3, 1]))
    with pytest.raises(ValueError, match="env_index"):
        observe_mod.local_view(cfg.env, env.world, env.state.uav_xy, env_index=np.arange(2))


def test_pack_adjacency_round_trip():
    adj = np.random.default_rng(0).random((5, 7, 7)) < 0.5
    assert np.array_equal(unpack_adjacency(pack_adjacency(adj), 7), adj)


# --------------------------------------------------------------------------- bytes

def test_paper_bytes_per_step_within_a_twentieth_of_full_obs():
    cfg, episodes, _ = run_episodes("paper", 2, 256, seed=0)
    U, S, Ls, D = 20, 27, 40, 11
    assert full_obs_bytes_per_step(cfg.env) == 2 * 4 * (U * 3 * S * S + 3 * Ls * Ls + U * 2 + U * D)
    replay = CompactReplay(cfg.env, 25_000, 256)
    for ep in episodes:
        replay.add(ep)
    assert replay.stored_nbytes() <= replay.nbytes()
    ratio = replay.bytes_per_step() / full_obs_bytes_per_step(cfg.env)
    assert ratio <= 1 / 20, ratio


def test_bench_replay_tiny_smoke():
    out = bench_replay("tiny", hidden_size=8, batch_size=16, capacity_steps=200, num_envs=2,
                       sample_repeats=2)
    for key in ("bytes_per_step", "full_obs_bytes_per_step", "ratio", "inserts_episodes_per_s",
                "inserts_steps_per_s", "sample_ms", "checkpoint_save_s_per_10k_steps"):
        assert np.isfinite(out[key]) and out[key] > 0, key
    assert out["stored_steps"] == 200
    # the checkpointed replay is about its stored bytes (the live rows and slots, 10k steps)
    stored_mib_per_10k = out["bytes_per_step"] * 1e4 / 2**20
    assert stored_mib_per_10k * 0.9 < out["checkpoint_mib_per_10k_steps"] < stored_mib_per_10k * 1.2


# --------------------------------------------------------------------------- bad input

def test_replay_bad_input():
    cfg, episodes, _ = run_episodes("tiny", 1, 4, seed=2)
    ep = episodes[0]
    with pytest.raises(ValueError, match="capacity_steps"):
        CompactReplay(cfg.env, 0, 4)
    with pytest.raises(ValueError, match="hidden_size"):
        CompactReplay(cfg.env, 10, -1)
    with pytest.raises(ValueError, match="hidden_dtype"):
        CompactReplay(cfg.env, 10, 4, hidden_dtype="int8")
    with pytest.raises(ValueError, match="env_cfg"):
        CompactReplay("tiny", 10, 4)
    replay = CompactReplay(cfg.env, 1000, 4)
    with pytest.raises(ValueError, match="empty"):
        replay.sample(1)
    with pytest.raises(ValueError, match="empty"):
        replay.bytes_per_step()
    with pytest.raises(ValueError, match="Episode"):
        replay.add({"actions": ep.actions})
    replay.add(ep)
    with pytest.raises(ValueError, match="exceeds the 40 stored steps"):
        replay.sample(41)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="batch_size"):
            replay.sample(bad)
    # an episode from another config, wrong hidden size, missing hidden state
    _, small_eps, _ = run_episodes("small", 1, 4, seed=2, steps=3)
    with pytest.raises(ValueError, match=r"episode\.\w+: expected shape"):
        replay.add(small_eps[0])
    with pytest.raises(ValueError, match="episode.hidden"):
        CompactReplay(cfg.env, 1000, 5).add(ep)
    with pytest.raises(ValueError, match="episode.hidden"):
        CompactReplay(cfg.env, 1000, 0).add(ep)
    from dataclasses import replace
    with pytest.raises(ValueError, match="episode.rewards"):
        replay.add(replace(ep, rewards=ep.rewards[:-1]))
    with pytest.raises(ValueError, match="at least one transition"):
        replay.add(replace(ep, actions=ep.actions[:0]))
    assert len(replay) == 40  # failed adds leave the replay unchanged


def test_collector_bad_input():
    cfg = load_config("tiny")
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=0)
    U = cfg.env.num_uavs
    col = EpisodeCollector(env, 4)
    _, info = env.reset()
    with pytest.raises(ValueError, match="start"):
        col.add(np.zeros((2, U), int), np.zeros((2, U)), info, np.zeros((2, U, 4), np.float32))
    with pytest.raises(ValueError, match="hidden states: expected shape"):
        col.start(info, np.zeros((2, U, 5), np.float32))
    with pytest.raises(ValueError, match="got None"):
        col.start(info, None)
    with pytest.raises(ValueError, match="adjacency"):
        col.start({}, np.zeros((2, U, 4), np.float32))
    col.start(info, np.zeros((2, U, 4), np.float32))
    with pytest.raises(ValueError, match="no step"):
        col.finish()
    a = np.zeros((2, U), int)
    _, r, _, _, info = env.step(a)
    with pytest.raises(ValueError, match="actions: expected shape"):
        col.add(a[:1], r, info, np.zeros((2, U, 4), np.float32))
    with pytest.raises(ValueError, match="actions: expected values"):
        col.add(a + NUM_ACTIONS, r, info, np.zeros((2, U, 4), np.float32))
    with pytest.raises(ValueError, match="reward: expected shape"):
        col.add(a, r[:, :1], info, np.zeros((2, U, 4), np.float32))
    with pytest.raises(ValueError, match="float16 range"):
        col.add(a, r, info, np.full((2, U, 4), 1e6, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        col.add(a, r, info, np.full((2, U, 4), np.nan, np.float32))
    col.add(a, r, info, np.zeros((2, U, 4), np.float32))
    with pytest.raises(ValueError, match="once after every env.step"):
        col.add(a, r, info, np.zeros((2, U, 4), np.float32))
    env.reset()
    with pytest.raises(ValueError, match="reset since start"):
        col.add(a, r, info, np.zeros((2, U, 4), np.float32))
    assert len(col.finish(3)) == 2
    with pytest.raises(ValueError, match="hidden_size"):
        EpisodeCollector(env, -1)
    col0 = EpisodeCollector(env, 0)
    _, info = env.reset()
    with pytest.raises(ValueError, match="must be None"):
        col0.start(info, np.zeros((2, U, 4), np.float32))
    assert isinstance(Episode, type)


# --------------------------------------------------------------------------- n-step

@pytest.mark.parametrize("n_step", [2, 3, 50])
def test_n_step_rewards_next_states_and_discounts(n_step):
    """Every live row as an n-step transition: the discounted reward sum, the state (and hidden
    state) k = min(n, steps left) later, γ^k; the ring wraps inside the stored episodes."""
    cfg, episodes, rec = run_episodes("tiny", 2, 4, seed=3, hidden_dtype="float32")
    replay = CompactReplay(cfg.env, 100, 4, hidden_dtype="float32")   # 2 × 40 steps, then wrap
    _, first, first_rec = run_episodes("tiny", 1, 4, seed=9, steps=30, hidden_dtype="float32")
    replay.add(first[0])
    for ep in episodes:
        replay.add(ep)
    gamma = 0.9
    batch = replay._gather((replay._head + np.arange(len(replay))) % replay.capacity, n_step, gamma)
    T = cfg.env.episode_length
    assert len(replay) == 2 * T and replay.num_episodes == 2
    for i in range(len(batch["t"])):
        e, t = int(batch["episode_id"][i]) - 1, int(batch["t"][i])
        k = min(n_step, T - t)
        want = sum(gamma ** j * rec["rewards"][t + j][e] for j in range(k))
        assert np.allclose(batch["rewards"][i], want, rtol=1e-5, atol=1e-5)
        assert batch["discount"][i] == pytest.approx(gamma ** k)
        for key in OBS_KEYS:
            assert np.array_equal(batch["next_obs"][key][i], rec["obs"][t + k][key][e])
        assert np.array_equal(batch["next_adjacency"][i], rec["adj"][t + k][e])
        assert np.array_equal(batch["next_hidden"][i], rec["hidden"][t + k][e])
        assert np.array_equal(batch["actions"][i], rec["actions"][t][e])


def test_n_step_rewards_never_read_rows_past_the_newest_step():
    """A ring not yet full: rows after the newest step are unwritten memory (here NaN, as
    np.empty may hold). A transition near the episode end sums only its own k rewards, so every
    reward of the batch is finite and equals the sum over the stored steps."""
    cfg, episodes, rec = run_episodes("tiny", 1, 4, seed=3, hidden_dtype="float32")
    replay = CompactReplay(cfg.env, 100, 4, hidden_dtype="float32")   # 40 of 100 rows written
    replay._rows["rewards"][:] = np.nan
    replay.add(episodes[0])
    gamma, T = 0.9, cfg.env.episode_length
    batch = replay._gather(np.arange(T), 4, gamma)
    assert np.isfinite(batch["rewards"]).all()
    last = T - 1                                   # k = 1: its own reward only
    assert np.allclose(batch["rewards"][last], rec["rewards"][last][0], rtol=1e-5, atol=1e-5)


def test_one_step_sampling_has_no_discount_and_n_step_is_checked():
    cfg, episodes, _ = run_episodes("tiny", 1, 0, seed=4)
    replay = CompactReplay(cfg.env, 100, 0)
    replay.add(episodes[0])
    assert "discount" not in replay.sample(8, 0)
    one = replay.sample(8, 5)
    same = replay.sample(8, 5, n_step=1, gamma=0.5)
    assert np.array_equal(one["rewards"], same["rewards"])
    for bad in (0, 1.5, -2):
        with pytest.raises(ValueError, match="n_step"):
            replay.sample(8, 0, n_step=bad)


def test_one_table_describes_collected_and_stored_episodes():
    """episode_fields is the one (name, where, shape, dtype) table: a collected episode has
    exactly its arrays, and the replay's ring and slots are built from it."""
    from sagmcs.config import load_config
    from sagmcs.env.batched import SagMcsEnv
    from sagmcs.policies import RandomPolicy
    from sagmcs.replay import CompactReplay
    from sagmcs.replay.episode import STATE, STEP, WORLD, episode_fields
    from sagmcs.rollout import play_episodes
    cfg = load_config("tiny", ["env.episode_length=6"])
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=0)
    episodes, _ = play_episodes(env, RandomPolicy(env, seed=0), 3, hidden_size=4)
    fields = episode_fields(cfg.env, 4)
    T = 6
    for f in fields:
        arr = getattr(episodes[0], f.name)
        assert arr.shape == {WORLD: (), STATE: (T + 1,), STEP: (T,)}[f.per] + f.shape, f.name
        assert arr.dtype == f.dtype, f.name
    replay = CompactReplay(cfg.env, 20, 4)
    assert set(replay._rows) == {f.name for f in fields if f.per != WORLD} | {"slot", "t"}
    assert {f"final_{f.name}" for f in fields if f.per == STATE} <= set(replay._slots)
