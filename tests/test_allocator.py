"""The command line's allocator tuning: freed frame-sized buffers are reused, not faulted in anew."""

import platform
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")

# Frame-sized arrays allocated and freed over and over, as a streaming loop does: page faults per round.
SCRIPT = """
import resource, sys
import numpy as np
if sys.argv[1] == "tuned":
    from streamer.allocator import keep_freed_memory
    assert keep_freed_memory()
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
n = (1 << 20) // 8  # 1 MiB of float64, a 640x480 float32 image's size
def one_round():
    a, b = np.ones(n), np.ones(n)
    c = a + b
one_round()  # the first round's pages are new either way
f0 = faults()
for _ in range(50):
    one_round()
print((faults() - f0) / 50)
"""


def faults_per_round(mode: str) -> float:
    out = subprocess.run([sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, check=True)
    return float(out.stdout)


def test_freed_buffers_are_reused_without_page_faults():
    # 3 MiB a round: 768 pages if each were fresh. Untuned, glibc hands the freed buffers back and most
    # pages are faulted in anew each round (736 here); tuned, none are. Without the first figure the
    # loop would not exercise what the tuning is for, and "tuned < 5" would prove nothing.
    default, tuned = faults_per_round("default"), faults_per_round("tuned")
    assert default > 256, f"untuned: {default} faults a round; the loop no longer frees memory to the kernel"
    assert tuned < 5, f"tuned: {tuned} faults a round"

