"""Does it learn? The tiny preset (160 episodes) trained serially for a minute or two beats the random policy's
evaluation CFE by a clear margin on the same evaluation seeds (seeded, so repeatable)."""

from sagmcs.config import load_config
from sagmcs.policies import RandomPolicy
from sagmcs.rollout import evaluate_policy
from sagmcs.train.checkpoint import load_checkpoint
from sagmcs.train.serial import evaluate_network, train_serial

EVAL_EPISODES, EVAL_SEED = 24, 777


def test_tiny_preset_learns_to_beat_random(tmp_path):
    cfg = load_config("tiny", ["eval.interval_updates=100000"])
    train_serial(cfg, tmp_path / "run")
    _, payload = load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt", expect=cfg)
    learned = evaluate_network(cfg, payload["learner"]["model"], float(payload["learner"]["alpha"]),
                               EVAL_EPISODES, EVAL_SEED)
    rand = evaluate_policy(cfg, lambda env: RandomPolicy(env, seed=0), EVAL_EPISODES, EVAL_SEED)
    assert learned["cfe"].mean() > 2.0 * rand["cfe"].mean(), (learned["cfe"].mean(), rand["cfe"].mean())
    assert learned["reward"].mean() > rand["reward"].mean() + 50
