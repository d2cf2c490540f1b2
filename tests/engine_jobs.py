"""Job functions for tests/test_engines.py: module level, so pool and Ray workers can import them."""

from __future__ import annotations


def square(job: int) -> int:
    """job², except that 3 is refused: the failing job of the tests."""
    if job == 3:
        raise ValueError(f"job {job} refused")
    return job * job
