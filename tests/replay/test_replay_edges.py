"""The compact replay at its edges: capacities of exactly one episode and one step, hidden states
stored in another dtype than collected, the dtypes a sampled batch has, n-step sums without a
γ, and joining batches sampled from several shards. Each kills mutants that survived
`make mutation` (docs/testing.md)."""

import numpy as np
import pytest

from sagmcs.config import load_config
from sagmcs.replay import CompactReplay, concat_batches, deal_batches
from sagmcs.replay.storage import _block
from tests.replay.test_replay import run_episodes


def test_an_episode_exactly_as_long_as_the_capacity_fits():
    cfg, episodes, _ = run_episodes("tiny", 1, 0, seed=3)
    replay = CompactReplay(cfg.env, cfg.env.episode_length, 0)
    replay.add(episodes[0])
    assert len(replay) == cfg.env.episode_length and replay.num_episodes == 1


def test_a_one_step_capacity_is_valid_and_zero_is_not():
    cfg = load_config("tiny")
    assert CompactReplay(cfg.env, 1, 0).capacity == 1
    with pytest.raises(ValueError, match="capacity"):
        CompactReplay(cfg.env, 0, 0)


def test_hidden_states_are_stored_in_the_replays_dtype():
    """Episodes collected with float32 hidden states, stored as float16: a sample holds the
    float16-rounded values (as float32), for hidden and next hidden alike."""
    cfg, episodes, rec = run_episodes("tiny", 1, 4, seed=6, hidden_dtype="float32")
    assert episodes[0].hidden.dtype == np.float32
    replay = CompactReplay(cfg.env, 100, 4, hidden_dtype="float16")
    replay.add(episodes[0])
    batch = replay._gather(np.arange(len(replay)))
    for i, t in enumerate(batch["t"]):
        assert np.array_equal(batch["hidden"][i], rec["hidden"][t][0].astype(np.float16))
        assert np.array_equal(batch["next_hidden"][i],
                              rec["hidden"][t + 1][0].astype(np.float16))


def test_sampled_batch_dtypes():
    cfg, episodes, _ = run_episodes("tiny", 1, 4, seed=7)
    replay = CompactReplay(cfg.env, 100, 4)
    replay.add(episodes[0])
    batch = replay.sample(16, 0, n_step=3, gamma=0.9)
    assert batch["rewards"].dtype == np.float32 and batch["discount"].dtype == np.float32
    assert batch["hidden"].dtype == np.float32 and batch["next_hidden"].dtype == np.float32
    assert batch["done"].dtype == bool and batch["actions"].dtype.kind in "iu"


def test_n_step_without_a_gamma_sums_undiscounted_rewards():
    cfg, episodes, rec = run_episodes("tiny", 1, 0, seed=8)
    replay = CompactReplay(cfg.env, 100, 0)
    replay.add(episodes[0])
    batch = replay.sample(16, 1, n_step=3)
    T = cfg.env.episode_length
    for i, t in enumerate(batch["t"]):
        k = min(3, T - t)
        want = sum(rec["rewards"][t + j][0] for j in range(k))
        assert np.allclose(batch["rewards"][i], want, rtol=1e-5, atol=1e-5)
        assert batch["discount"][i] == 1.0


def test_concat_batches_joins_in_order_and_keeps_none_and_nesting():
    one = {"a": np.arange(3), "obs": {"x": np.zeros((3, 2))}, "hidden": None}
    two = {"a": np.arange(3, 5), "obs": {"x": np.ones((2, 2))}, "hidden": None}
    assert concat_batches([one]) is one
    both = concat_batches([one, two])
    assert both["a"].tolist() == [0, 1, 2, 3, 4] and both["hidden"] is None
    assert both["obs"]["x"].shape == (5, 2) and both["obs"]["x"][3:].sum() == 4



def test_deal_batches_gives_every_batch_a_block_of_every_part_in_contiguous_arrays():
    shard0 = {"a": np.arange(4), "obs": {"x": np.arange(8).reshape(4, 2)}, "hidden": None}
    shard1 = {"a": np.arange(10, 16), "obs": {"x": np.arange(10, 22).reshape(6, 2)}, "hidden": None}
    batches = deal_batches([shard0, shard1], 2)
    assert [b["a"].tolist() for b in batches] == [[0, 1, 10, 11, 12], [2, 3, 13, 14, 15]]
    assert batches[1]["obs"]["x"].tolist() == [[4, 5], [6, 7], [16, 17], [18, 19], [20, 21]]
    assert all(b["hidden"] is None and b["obs"]["x"].flags.c_contiguous for b in batches)
    assert [_block(6, 2, j) for j in range(2)] == [slice(0, 3), slice(3, 6)]
    whole = deal_batches([shard0, shard1], 1)[0]
    assert whole["a"].tolist() == [0, 1, 2, 3, 10, 11, 12, 13, 14, 15]
    assert sorted(np.concatenate([b["a"] for b in deal_batches([shard0, shard1], 3)]).tolist()) \
        == sorted(whole["a"].tolist())                  # uneven blocks: every row exactly once
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="batches"):
            deal_batches([whole], bad)


def test_samplers_reach_both_ends_of_their_window():
    from sagmcs.replay.samplers import Recent, uniform
    rng = np.random.default_rng(0)
    assert set(uniform(3, 300, rng).tolist()) == {0, 1, 2}
    assert set(Recent(2)(10, 300, rng).tolist()) == {8, 9}
    assert set(Recent(1)(10, 50, rng).tolist()) == {9}          # a window of one is valid
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="window"):
            Recent(bad)


def test_obs_shapes_are_the_envs_observation_shapes():
    from sagmcs.env.batched import SagMcsEnv
    from sagmcs.replay import obs_shapes
    cfg = load_config("tiny")
    obs, _ = SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=0).reset(seed=1)
    assert obs_shapes(cfg.env) == {k: v.shape[1:] for k, v in obs.items()}


def test_stored_bytes_are_the_live_rows_and_slots():
    cfg, episodes, _ = run_episodes("tiny", 2, 4, seed=9)
    replay = CompactReplay(cfg.env, 100, 4)
    replay.add(episodes[0])
    row = sum(a.nbytes // a.shape[0] for a in replay._rows.values())
    slot = sum(a.nbytes // a.shape[0] for a in replay._slots.values())
    T = cfg.env.episode_length
    assert replay.stored_nbytes() == T * row + slot
    replay.add(episodes[1])
    assert replay.stored_nbytes() == 2 * T * row + 2 * slot
    assert replay.bytes_per_step() == pytest.approx((T * row + slot) / T)
    with pytest.raises(ValueError, match="bytes_per_step: the replay is empty"):
        CompactReplay(cfg.env, 100, 4).bytes_per_step()


def test_hidden_states_beyond_the_storage_range_are_refused_on_add():
    """Collected in float32, stored in float16: values float16 cannot hold are refused with the
    storage's own message, not silently stored as inf."""
    cfg, episodes, _ = run_episodes("tiny", 1, 4, seed=6, hidden_dtype="float32",
                                    hidden_scale=1e6)
    replay = CompactReplay(cfg.env, 100, 4, hidden_dtype="float16")
    with pytest.raises(ValueError, match="add: hidden states exceed the float16 range"):
        replay.add(episodes[0])
    assert len(replay) == 0


def test_bad_episodes_name_what_is_wrong():
    import dataclasses
    cfg, episodes, _ = run_episodes("tiny", 1, 4, seed=6)
    ep = episodes[0]
    T, U = cfg.env.episode_length, cfg.env.num_uavs
    replay = CompactReplay(cfg.env, 100, 4)
    cases = [(dataclasses.replace(ep, actions=ep.actions.tolist()), "actions"),
             (dataclasses.replace(ep, hidden=ep.hidden[:-1]),
              rf"episode.hidden: expected shape \({T + 1}, {U}, 4\), got \({T}, {U}, 4\)"),
             (dataclasses.replace(ep, hidden=None),
              rf"episode.hidden: expected shape \({T + 1}, {U}, 4\), got None"),
             (dataclasses.replace(ep, weights_version=1.5), "weights_version"),
             ("not an episode", "add: expected an Episode, got str")]
    for bad, needle in cases:
        with pytest.raises(ValueError, match=needle):
            replay.add(bad)
    assert len(replay) == 0
    with pytest.raises(ValueError, match="sample: the replay is empty"):
        replay.sample(4, 0)
    replay.add(ep)
    with pytest.raises(ValueError, match=r"\[-1, 2\]"):
        replay.sample(2, 0, sampler=lambda live, n, rng: np.array([-1, 2]))


def _same_batches(a, b):
    for key in a:
        if isinstance(a[key], dict):
            _same_batches(a[key], b[key])
        elif a[key] is not None:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize("hidden_size", [0, 3])
def test_a_restored_replay_samples_and_evicts_exactly_as_the_saved_one(tmp_path, hidden_size):
    """Saved after the ring wrapped (an episode split across its end), loaded through torch.save
    and weights-only torch.load into a fresh replay: the same batches from the replay's own
    generator and from a given one, n-step included, and the same evictions afterwards."""
    import torch

    from tests.replay.test_replay import run_episodes
    batches = [run_episodes("tiny", 2, hidden_size, seed=20 + s)[1] for s in range(4)]
    cfg = load_config("tiny")
    saved = CompactReplay(cfg.env, 100, hidden_size, seed=5)
    for episode in batches[0] + batches[1] + batches[2][:1]:
        saved.add(episode)
    assert saved._head != 0                                   # the ring has wrapped
    torch.save(saved.state_dict(), tmp_path / "replay.pt")
    restored = CompactReplay(cfg.env, 100, hidden_size, seed=99)
    restored.load_state_dict(torch.load(tmp_path / "replay.pt", weights_only=True))
    assert len(restored) == len(saved) and restored.stats() == saved.stats()
    for _ in range(3):
        _same_batches(saved.sample(16), restored.sample(16))
        _same_batches(saved.sample(8, 7, n_step=3, gamma=0.9), restored.sample(8, 7, n_step=3, gamma=0.9))
    for episode in batches[2][1:] + batches[3]:
        saved.add(episode)
        restored.add(episode)
        _same_batches(saved.sample(32, 3), restored.sample(32, 3))
    assert restored.stats() == saved.stats()


def test_a_replay_state_of_other_shapes_is_refused():
    from tests.replay.test_replay import run_episodes
    cfg, episodes, _ = run_episodes("tiny", 2, 3, seed=1)
    small = CompactReplay(cfg.env, 60, 3)
    big = CompactReplay(cfg.env, 200, 3)
    for episode in episodes:
        big.add(episode)
    with pytest.raises(ValueError, match="does not fit"):
        small.load_state_dict(big.state_dict())
    with pytest.raises(ValueError, match="does not fit"):
        CompactReplay(cfg.env, 200, 0).load_state_dict(big.state_dict())
