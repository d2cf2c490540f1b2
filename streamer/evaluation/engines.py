"""Run one function over many independent jobs, in a local process pool or on a Ray cluster.

An evaluation is one task per sequence. `run_tasks` hands back each result as soon as it is ready, so
the caller (the only process that writes files) can save it at once, and a job that raises becomes a
`TaskFailed` instead of stopping the others. The pool needs nothing beyond the standard library; Ray is
imported only when asked for, so it stays an optional extra."""

from __future__ import annotations

import logging
import multiprocessing
import os
import re
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from tqdm import tqdm

from streamer.config import ConfigError

ENGINES = "'pool', 'ray' or 'ray:ADDRESS'"
RAY_MISSING = "--engine ray needs Ray: pip install 'artistream[ray]'"
LOCAL_OBJECT_STORE = 200 * 1024**2  # bytes; jobs and results are small records
_COLOUR = re.compile(r"\x1b\[[0-9;]*m")  # Ray colours the task name in its tracebacks


@dataclass(frozen=True)
class TaskFailed:
    """A job whose function raised: what it raised, in one line, and the traceback."""

    message: str
    traceback: str


def parse_engine(spec: str) -> tuple[str, str | None]:
    """'pool' -> ('pool', None); 'ray' -> ('ray', None); 'ray:ADDRESS' -> ('ray', 'ADDRESS')
    (e.g. ray:auto, ray:10.0.0.5:6379, ray:ray://head:10001). Anything else raises ConfigError."""
    if spec in ("pool", "ray"):
        return spec, None
    kind, sep, address = spec.partition(":")
    if kind == "ray" and sep and address.strip():
        return "ray", address.strip()
    raise ConfigError(f"--engine: expected {ENGINES}, got {spec!r}")


def run_tasks(
    fn: Callable[[Any], Any],
    jobs: list,
    engine: str = "pool",
    workers: int = 1,
    progress: bool = True,
    desc: str = "sequences",
) -> Iterator[tuple[int, Any]]:
    """Run fn(job) for every job; yield (index into jobs, result) as each finishes, in any order.

    A job whose fn raised yields (index, TaskFailed) and the others go on. fn must be a module-level
    function (it is pickled by reference and imported by the workers). engine is a spec for
    `parse_engine`. pool: workers == 1 runs the jobs here one after another, more in that many
    processes. ray: connects to ADDRESS if given, otherwise starts a local instance with `workers` CPUs
    (and shuts down what it started when done); every job is one task with one CPU."""
    kind, address = parse_engine(engine)
    if workers < 1:
        raise ConfigError(f"--workers: expected at least 1, got {workers}")
    if not jobs:
        return
    ray = _import_ray() if kind == "ray" else None
    with tqdm(total=len(jobs), desc=desc, unit="seq", disable=None if progress else True) as bar:
        if kind == "ray":
            results = _run_ray(ray, fn, jobs, address, workers)
        elif workers == 1:
            results = ((i, _guarded(fn, job)) for i, job in enumerate(jobs))
        else:
            results = _run_pool(fn, jobs, workers)
        try:
            for item in results:
                bar.update()
                yield item
        finally:
            results.close()


def _one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def _guarded(fn: Callable[[Any], Any], job: Any) -> Any:
    """fn(job), or a TaskFailed with what it raised (module level, so pool workers can unpickle it)."""
    try:
        return fn(job)
    except Exception as exc:
        return TaskFailed(_one_line(exc), traceback.format_exc())


def _run_pool(fn: Callable[[Any], Any], jobs: list, workers: int) -> Iterator[tuple[int, Any]]:
    # Fresh interpreters rather than fork: the caller may already hold threads (torch, open3d) that a
    # forked child would inherit in an unknown state.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=context) as pool:
        pending: dict[Future, int] = {pool.submit(_guarded, fn, job): i for i, job in enumerate(jobs)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    i = pending.pop(future)
                    exc = future.exception()  # only what _guarded cannot catch: a dead worker, pickling
                    if exc is None:
                        yield i, future.result()
                    else:
                        yield i, TaskFailed(_one_line(exc), "".join(traceback.format_exception(exc)))
        finally:
            if pending:  # interrupted (Ctrl-C, SIGTERM) or abandoned: stop the workers, do not wait for them
                # Python 3.11's executor has no public way to stop a running worker (3.14 adds one).
                workers = list((getattr(pool, "_processes", None) or {}).values())
                pool.shutdown(wait=False, cancel_futures=True)
                for process in workers:
                    process.terminate()


def _import_ray() -> ModuleType:
    try:
        import ray
    except ImportError:
        raise ConfigError(RAY_MISSING) from None
    return ray


def _run_ray(
    ray: ModuleType, fn: Callable[[Any], Any], jobs: list, address: str | None, workers: int
) -> Iterator[tuple[int, Any]]:
    from ray.exceptions import RayError, RayTaskError

    started = not ray.is_initialized()
    pending: dict[Any, int] = {}
    try:
        if started and address is not None:
            try:
                ray.init(address=address)
            except ConnectionError as e:
                raise ConfigError(f"--engine ray:{address}: cannot reach the cluster ({e})") from None
        elif started:  # a throwaway instance on this machine: quiet, small, and no usage reports
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            ray.init(
                address="local",  # a new instance even where RAY_ADDRESS names a cluster
                num_cpus=workers,
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.WARNING,
                object_store_memory=LOCAL_OBJECT_STORE,
            )
        task = ray.remote(num_cpus=1)(fn)
        pending = {task.remote(job): i for i, job in enumerate(jobs)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except RayTaskError as exc:  # fn raised: report the original exception
                    cause = exc.cause if isinstance(exc.cause, BaseException) else exc
                    result = TaskFailed(_one_line(cause), _COLOUR.sub("", str(exc)))
                except RayError as exc:  # its worker or node died, it was cancelled, ...
                    result = TaskFailed(_one_line(exc), _COLOUR.sub("", str(exc)))
                yield i, result
    finally:
        if started:
            ray.shutdown()
        else:  # the caller's connection: leave it up, but leave none of our tasks running on it
            for ref in pending:
                ray.cancel(ref)
