"""Helpers of `artistream bench`: the memory run's peak RSS is its own process's."""

import multiprocessing
import sys

import pytest

from streamer.bench import peak_rss_mb, rss_mb


def _child_peak() -> float:
    return peak_rss_mb()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc")
def test_a_spawned_process_does_not_report_its_parents_peak():
    """The bench's memory run is spawned by a process that holds a sequence's frames: Linux's ru_maxrss
    would report that parent's peak in the child."""
    held = b"\x01" * (400 << 20)  # every byte written: resident
    assert peak_rss_mb() >= rss_mb() >= 400
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        child = pool.apply(_child_peak)
    del held
    assert 0 < child < 300
