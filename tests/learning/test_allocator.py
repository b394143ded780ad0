"""malloc keeps freed memory in processes that train: repeated large allocations stop faulting."""

import os
import subprocess
import sys

import pytest

PROBE = """
import resource, sys
import numpy as np
from sagmcs.learning.allocator import keep_freed_memory
took = keep_freed_memory()

def step():                                 # an update's pattern: many blocks, then all freed
    blocks = [np.ones(1 << 19) for _ in range(10)]           # 10 × 4 MiB
    del blocks

for _ in range(3):
    step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    step()
print(took, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _probe(keep: str) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True,
                         env={**os.environ, "SAGMCS_KEEP_FREED_MEMORY": keep})
    took, faults = out.stdout.split()
    return took, int(faults)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc settings")
def test_freed_blocks_are_reused_instead_of_faulted_in_again():
    took, faults = _probe("1")
    default_took, default_faults = _probe("0")
    assert (took, default_took) == ("True", "False")
    assert default_faults > 20 * 10 * 1024 // 4     # 4 MiB = 1,024 pages, faulted in again
    assert faults < default_faults / 20
