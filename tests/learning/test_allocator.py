"""malloc keeps freed memory in processes that train: repeated large allocations stop faulting."""

import os
import resource
import subprocess
import sys

import numpy as np
import pytest

from sagmcs.learning.allocator import keep_freed_memory

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc settings")


def _step(mib: int):
    """An update's pattern: many large blocks, then all freed."""
    blocks = [np.ones(mib << 17) for _ in range(10)]          # 10 × mib MiB
    del blocks


def _faults_of_steps(mib: int) -> int:
    for _ in range(3):
        _step(mib)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(20):
        _step(mib)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


PROBE = """
from tests.learning.test_allocator import _faults_of_steps
print(_faults_of_steps({mib}))
"""


@pytest.mark.parametrize("mib", [4, 48])    # below and above glibc's largest mmap threshold
def test_freed_blocks_are_reused_instead_of_faulted_in_again(mib):
    assert keep_freed_memory() is True                       # in this process, as make_learner does
    faults = _faults_of_steps(mib)
    default = int(subprocess.run([sys.executable, "-c", PROBE.format(mib=mib)], capture_output=True,
                                 text=True, check=True, env=dict(os.environ)).stdout)  # glibc's defaults
    assert default > 20 * 10 * 100                          # every block faulted in again
    assert faults < default / 20


def test_the_environment_variable_leaves_the_defaults(monkeypatch):
    monkeypatch.setenv("SAGMCS_KEEP_FREED_MEMORY", "0")
    assert keep_freed_memory() is False
