"""The task engines: a local process pool and a local Ray instance give the same results as a loop."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
from engine_jobs import square

from streamer.config import ConfigError
from streamer.evaluation.engines import TaskFailed, parse_engine, run_tasks

JOBS = [0, 1, 2, 3, 4, 5, 6]
RAY_DEADLINE_S = 240  # the whole Ray test, start-up included; the machine may be busy


def expected() -> dict[int, object]:
    return {i: square(j) for i, j in enumerate(JOBS) if j != 3}


def check(results: list[tuple[int, object]]) -> None:
    """Every job once; the good ones as a plain loop gives them, job 3 a TaskFailed saying why."""
    assert sorted(i for i, _ in results) == list(range(len(JOBS)))
    got = dict(results)
    failed = got.pop(JOBS.index(3))
    assert got == expected()
    assert isinstance(failed, TaskFailed)
    assert failed.message == "ValueError: job 3 refused"
    assert "\n" not in failed.message
    assert "square" in failed.traceback and "job 3 refused" in failed.traceback
    assert "\x1b" not in failed.traceback  # plain text, for a file


@pytest.mark.parametrize(
    "spec, parsed",
    [
        ("pool", ("pool", None)),
        ("ray", ("ray", None)),
        ("ray:auto", ("ray", "auto")),
        ("ray:10.0.0.5:6379", ("ray", "10.0.0.5:6379")),
        ("ray:ray://head:10001", ("ray", "ray://head:10001")),
    ],
)
def test_parse_engine(spec, parsed):
    assert parse_engine(spec) == parsed


@pytest.mark.parametrize("spec", ["", "Pool", "pool:4", "ray:", "ray: ", "dask", "process"])
def test_parse_engine_rejects(spec):
    with pytest.raises(ConfigError, match="'pool', 'ray' or 'ray:ADDRESS'"):
        parse_engine(spec)


@pytest.mark.parametrize("workers", [1, 2])
def test_pool(workers):
    check(list(run_tasks(square, JOBS, engine="pool", workers=workers, progress=False)))


def test_pool_stops_when_left_early():
    results = run_tasks(square, JOBS, engine="pool", workers=2, progress=False)
    next(results)
    results.close()  # what a `break` or Ctrl-C in the caller's loop does: pending jobs are cancelled


def test_serial_runs_in_order_here():
    assert [i for i, _ in run_tasks(square, JOBS, workers=1, progress=False)] == list(range(len(JOBS)))


def test_no_jobs_and_bad_arguments():
    assert list(run_tasks(square, [], engine="ray", workers=2)) == []  # starts nothing
    with pytest.raises(ConfigError, match="--workers"):
        list(run_tasks(square, JOBS, workers=0))
    with pytest.raises(ConfigError, match="--engine"):
        list(run_tasks(square, JOBS, engine="threads"))


def test_ray_missing(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(ConfigError, match=r"pip install 'artistream\[ray\]'"):
        list(run_tasks(square, JOBS, engine="ray", progress=False))


@pytest.fixture
def deadline():
    """Interrupt a hung test instead of waiting forever (run_tasks shuts Ray down on the way out)."""

    def expire(signum, frame):
        raise TimeoutError(f"no result within {RAY_DEADLINE_S} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(RAY_DEADLINE_S)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


@pytest.mark.slow
def test_ray_local(monkeypatch, deadline):
    ray = pytest.importorskip("ray")
    # Ray's workers import `square` from its module: this folder is not a package, so hand them its
    # path (the local instance's workers inherit this environment).
    here = str(Path(__file__).parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p))
    assert not ray.is_initialized()
    check(list(run_tasks(square, JOBS, engine="ray", workers=2, progress=False)))
    assert not ray.is_initialized()

    results = run_tasks(square, JOBS, engine="ray", workers=2, progress=False)
    next(results)
    assert ray.is_initialized()
    results.close()  # the caller left its loop early (`break`, Ctrl-C): the instance goes all the same
    assert not ray.is_initialized()
