"""What the CLI tests share: running ``python -m sagmcs`` and a quick training config."""

import subprocess
import sys

QUICK = ["--set", "env.episode_length=10", "--set", "replay.min_size=20", "--set",
         "learning.batch_size=8", "--set", "eval.episodes=2", "--set", "eval.interval_updates=8"]


def run(*args, rc=0):
    proc = subprocess.run([sys.executable, "-m", "sagmcs", *args], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == rc, proc.stderr[-2000:]
    return proc
