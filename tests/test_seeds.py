"""Training and evaluation worlds come from disjoint seed ranges (sagmcs.seeds)."""

from __future__ import annotations

import numpy as np
import pytest

from sagmcs.config import ConfigError, load_config
from sagmcs.seeds import TRAIN_SEED_BASE, check_eval_seed, episode_seed


def test_train_seed_base_is_two_to_the_32():
    assert TRAIN_SEED_BASE == 2**32


def test_episode_seed_is_above_the_eval_range_and_deterministic():
    seeds = [episode_seed(s, b) for s in (0, 1, 12345) for b in range(200)]
    assert all(isinstance(x, int) for x in seeds)
    assert min(seeds) >= 2**32 and max(seeds) < 2**33
    assert seeds == [episode_seed(s, b) for s in (0, 1, 12345) for b in range(200)]
    assert len(set(seeds)) == len(seeds)                 # batches and runs get distinct worlds
    assert episode_seed(0, 1) != episode_seed(1, 0)
    # a fixed value pins the derivation (SeedSequence([seed, batch, 0x5A6]))
    expected = 2**32 + int(np.random.SeedSequence([3, 7, 0x5A6]).generate_state(1)[0])
    assert episode_seed(3, 7) == expected


def test_episode_seed_is_used_by_training():
    from sagmcs.train import serial
    assert serial.episode_seed is episode_seed


def test_env_accepts_training_seeds():
    from sagmcs.env import make_env
    env = make_env("tiny", num_envs=2)
    a, _ = env.reset(seed=episode_seed(0, 0))
    b, _ = env.reset(seed=episode_seed(0, 0))
    c, _ = env.reset(seed=episode_seed(0, 1))
    np.testing.assert_array_equal(a["self"], b["self"])
    assert not np.array_equal(a["self"], c["self"])


@pytest.mark.parametrize("seed,batches", [(0, 1), (12345, 3), (2**32 - 1, 1), (2**32 - 64, 64),
                                          (2**32 - 1024, 1024)])
def test_check_eval_seed_accepts_held_out_seeds(seed, batches):
    check_eval_seed(seed, batches)


@pytest.mark.parametrize("seed,batches", [(2**32, 1), (2**32 - 1, 2), (2**32 - 63, 64),
                                          (2**33, 1), (-1, 1), (-(2**40), 1), (1.5, 1)])
def test_check_eval_seed_rejects_seeds_reaching_training_or_negative(seed, batches):
    with pytest.raises(ValueError, match="seed"):
        check_eval_seed(seed, batches)


def test_check_eval_seed_rejects_every_training_seed():
    for b in range(20):
        with pytest.raises(ValueError):
            check_eval_seed(episode_seed(0, b))


def _never(env):
    raise AssertionError("evaluate_policy built a policy for a refused seed")


@pytest.mark.parametrize("seed,episodes", [(2**32, 1), (-1, 1), (2**32 - 1, 65),
                                           (2**32 - 2, 129), (episode_seed(0, 0), 4)])
def test_evaluate_policy_refuses_training_and_negative_seeds(seed, episodes):
    from sagmcs.rollout import evaluate_policy
    cfg = load_config("tiny")
    with pytest.raises(ValueError, match="seed"):
        evaluate_policy(cfg, _never, episodes=episodes, seed=seed)


def test_evaluate_policy_accepts_the_last_held_out_seed():
    """seed 2**32 − 1 with one batch is the top of the evaluation range."""
    from sagmcs.policies import make_policy
    from sagmcs.rollout import evaluate_policy
    cfg = load_config("tiny")
    out = evaluate_policy(cfg, lambda env: make_policy("random", env, seed=0), episodes=1,
                          seed=2**32 - 1)
    assert out["reward"].shape == (1,)


@pytest.mark.parametrize("seed", [2**32 - 1024, 2**32 - 1, 2**32, 2**40, -1])
def test_config_rejects_eval_seeds_near_or_in_the_training_range(seed):
    with pytest.raises(ConfigError) as err:
        load_config("tiny", [f"eval.seed={seed}"])
    assert str(err.value).startswith("eval.seed:")


@pytest.mark.parametrize("seed", [0, 12345, 2**32 - 1025])
def test_config_accepts_eval_seeds_below_the_margin(seed):
    assert load_config("tiny", [f"eval.seed={seed}"]).eval.seed == seed
