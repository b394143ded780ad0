"""Does it learn? The tiny preset (160 episodes) trained serially for a minute or two beats the
greedy heuristic (and so random) by a clear margin on the same evaluation seeds (seeded, so
repeatable; measured: CFE 0.418 vs greedy 0.183 and random 0.070, reward 307 vs 199 and 11)."""

import pytest

from sagmcs.config import load_config
from sagmcs.policies import GreedyPolicy, RandomPolicy
from sagmcs.rollout import evaluate_policy
from sagmcs.train.checkpoint import load_checkpoint
from sagmcs.train.serial import evaluate_network, train_serial

pytestmark = pytest.mark.slow

EVAL_EPISODES, EVAL_SEED = 24, 777


def test_tiny_preset_learns_to_beat_greedy(tmp_path):
    cfg = load_config("tiny", ["eval.interval_updates=100000"])
    train_serial(cfg, tmp_path / "run")
    _, payload = load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt", expect=cfg)
    learned = evaluate_network(cfg, payload["learner"]["model"], float(payload["learner"]["alpha"]),
                               EVAL_EPISODES, EVAL_SEED)
    rand = evaluate_policy(cfg, lambda env: RandomPolicy(env, seed=0), EVAL_EPISODES, EVAL_SEED)
    greedy = evaluate_policy(cfg, lambda env: GreedyPolicy(env), EVAL_EPISODES, EVAL_SEED)
    assert greedy["cfe"].mean() > 2.0 * rand["cfe"].mean()
    assert learned["cfe"].mean() > 1.5 * greedy["cfe"].mean(), (learned["cfe"].mean(),
                                                                greedy["cfe"].mean())
    assert learned["reward"].mean() > greedy["reward"].mean() + 50
