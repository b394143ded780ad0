"""Does it learn? The tiny preset (160 episodes) trained serially for a minute or two beats the
greedy heuristic (and so random) by a clear margin on the same evaluation seeds. Seeded, so
repeatable on one machine; CPUs with other vector units (AVX-512 against AVX2) round differently
and train a different policy from the same seed. Measured: CFE 0.418 vs greedy 0.183 and reward
307 vs 199 on the AVX-512 Xeon, CFE 0.328 vs 0.183 (Welch p 3e-4) and reward 245 vs 199 on an
AVX2 EPYC; so the bar is CFE ≥ 1.5× greedy and significantly higher, and a higher reward."""

import pytest
from scipy import stats

from sagmcs.config import load_config
from sagmcs.policies import GreedyPolicy, RandomPolicy
from sagmcs.rollout import evaluate_policy
from sagmcs.train.checkpoint import load_checkpoint
from sagmcs.train.builder import evaluate_network
from sagmcs.train.serial import train_serial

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
    assert stats.ttest_ind(learned["cfe"], greedy["cfe"], equal_var=False).pvalue < 0.01
    assert learned["reward"].mean() > greedy["reward"].mean()
