"""Live-like playback of a recorded source.

`fast`: every frame, as fast as the consumer goes. `realtime[:SPEED]`: frames are released at their
timestamps (divided by SPEED), like a camera into its driver's frame queue of `buffer` frames: a
consumer that falls further behind loses the oldest waiting frames, counted as dropped. The queue lets a
consumer that keeps up on average absorb a slow frame (the estimator's chunk updates take a few frame
periods every 8 frames) without losing any; `buffer=1` keeps only the newest frame. Decoding runs in a
background thread.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

from estimator.frame import Frame
from streamer.errors import FrameError, InputError
from streamer.sources.base import Source


@dataclass
class Skipped:
    """A frame that could not be decoded (skipped with a warning and counted)."""

    index: int
    error: FrameError


_END = object()


@dataclass
class _Failed:
    """An exception in the decode thread, handed to the consumer to re-raise (a dead thread would
    leave it waiting forever)."""

    error: BaseException


def parse_playback(spec: str) -> tuple[bool, float]:
    """'fast' → (False, 1); 'realtime' → (True, 1); 'realtime:2' → (True, 2)."""
    mode, _, speed = spec.partition(":")
    if mode == "fast" and not speed:
        return False, 1.0
    if mode == "realtime":
        try:
            value = float(speed) if speed else 1.0
        except ValueError:
            value = -1.0
        if value > 0:
            return True, value
    raise InputError(f"--playback: expected fast, realtime or realtime:SPEED (SPEED > 0), got {spec!r}")


class Playback:
    def __init__(self, source: Source, realtime: bool = False, speed: float = 1.0, prefetch: int = 8,
                 start: int = 0, stop: int | None = None, buffer: int = 4):
        if start < 0:
            raise InputError(f"--start: must be a frame index >= 0, got {start}")
        if stop is not None and stop < 0:
            raise InputError(f"--stop: must be a frame index >= 0, got {stop}")
        self.source, self.realtime, self.speed = source, realtime, speed
        self.buffer = max(1, int(buffer))  # realtime: frames waiting for the consumer at most
        self.indices = range(start, len(source) if stop is None else min(stop, len(source)))
        self.prefetch = prefetch
        self.dropped = 0  # realtime only: released frames the consumer never got
        self._stop = threading.Event()

    def _decode(self, i: int) -> Frame | Skipped:
        try:
            return self.source[i]
        except FrameError as e:
            return Skipped(i, e)

    def _put(self, out: queue.Queue, item) -> bool:
        """Put unless the consumer has stopped (then False)."""
        while not self._stop.is_set():
            try:
                out.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _fast(self, out: queue.Queue) -> None:
        try:
            for i in self.indices:
                if not self._put(out, self._decode(i)):
                    return
        except BaseException as e:
            self._put(out, _Failed(e))
            return
        self._put(out, _END)

    def _camera(self, waiting: deque, done: list, ready: threading.Condition) -> None:
        try:
            self._release(waiting, ready)
        except BaseException as e:
            with ready:
                waiting.append(_Failed(e))
        with ready:
            done[0] = True
            ready.notify()

    def _release(self, waiting: deque, ready: threading.Condition) -> None:
        """Release frame i at t0 + (ts_i − ts_0) / speed into the queue `waiting`; the oldest unread
        frame of a full queue is dropped, and a frame whose successor is already due is not even decoded."""
        ts = self.source.timestamps
        t0, ts0 = time.perf_counter(), ts[self.indices[0]] if len(self.indices) else 0.0
        due = lambda k: t0 + (ts[k] - ts0) / self.speed  # noqa: E731
        for n, i in enumerate(self.indices):
            if self._stop.is_set():
                return
            delay = due(i) - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            nxt = self.indices[n + 1] if n + 1 < len(self.indices) else None
            if nxt is not None and time.perf_counter() > due(nxt):
                with ready:
                    self.dropped += 1
                continue
            item = self._decode(i)
            with ready:
                if len(waiting) >= self.buffer:
                    waiting.popleft()
                    self.dropped += 1
                waiting.append(item)
                ready.notify()

    def __iter__(self) -> Iterator[Frame | Skipped]:
        self._stop.clear()
        if not self.realtime:
            q: queue.Queue = queue.Queue(maxsize=self.prefetch)
            worker = threading.Thread(target=self._fast, args=(q,), daemon=True, name="decode")
            worker.start()
            try:
                while (item := q.get()) is not _END:
                    if isinstance(item, _Failed):
                        raise item.error
                    yield item
            finally:
                self._stop.set()
            return
        waiting: deque = deque()
        done = [False]
        ready = threading.Condition()
        worker = threading.Thread(target=self._camera, args=(waiting, done, ready), daemon=True, name="camera")
        worker.start()
        try:
            while True:
                with ready:
                    while not waiting and not done[0]:
                        ready.wait()
                    if not waiting:
                        return
                    item = waiting.popleft()
                if isinstance(item, _Failed):
                    raise item.error
                yield item
        finally:
            self._stop.set()
