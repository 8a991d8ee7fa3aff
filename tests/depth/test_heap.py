"""dfdcal.depth.heap: freed memory is kept for the next map (glibc), in fresh processes
(the settings are process-wide and must precede the threads)."""

import platform
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc only")

# Two threads at a time allocate, touch and free arrays of 16-30 MB, as a depth map's
# temporaries are (above glibc's default 128 KiB mmap threshold, a thread arena's heap holds
# only two); prints the minor page faults of the last half of the rounds.
CHURN = """
import resource, sys
from concurrent.futures import ThreadPoolExecutor
import numpy as np
if sys.argv[1] == "retain":
    from dfdcal.depth.heap import retain_freed_memory
    assert retain_freed_memory()
def work(k):
    arrays = [np.ones(n) for n in (2_000_000, 3_000_000, 3_700_000, 2_500_000)]
    return sum(float(a[-1]) for a in arrays)
with ThreadPoolExecutor(2) as pool:
    for r in range(20):
        if r == 10:
            start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        list(pool.map(work, range(2)))
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start)
"""


def _faults(mode):
    out = subprocess.run([sys.executable, "-c", CHURN, mode], capture_output=True, text=True,
                         check=True)
    return int(out.stdout.split()[-1])


def test_freed_memory_is_reused_instead_of_faulted_in_again():
    # a round touches 2 x 90 MB = 44 thousand pages; glibc's defaults fault a fraction of
    # them in again every round (seen: 1.4-2.8 thousand), kept memory none after the first
    default, retained = _faults("default"), _faults("retain")
    assert default > 5000                      # the churn the module is there for (10 rounds)
    assert retained < 0.01 * default
