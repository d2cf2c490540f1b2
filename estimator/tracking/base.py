"""The point-tracker protocol: online chunks over one interaction segment.

A tracker lives for one segment at a time. The front-end `start`s it at the segment's (corrected) start,
`feed`s the segment's frames in order and `add_queries` on keyframes; every `step` frames the tracker
completes a chunk and returns the tracks of the last `window` frames (CoTracker3's online mode: window
16, step 8). Queries added after the segment start are tracked backwards to it over the segment's frame
buffer when `backward` is set, so every track covers the whole segment where its point was visible.
`tracks()` returns the whole segment so far; `flush()` completes a last, partial chunk at segment close.
The front-end hands every tracker the camera's motion (`set_motion_prior`) once, at construction; a
tracker that does not need it ignores it.

Conventions: pixels (u, v); uv is NaN where a point has no position; `visible` is the tracker's own
verdict (found and not occluded). Track ids are the column indices, stable within the segment.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

# (frame_a, frame_b, uv_a (N, 2)) -> predicted uv_b (N, 2), NaN where unknown: where static points of
# frame a would be in frame b under the camera's motion (from the segment's poses and depth).
MotionPrior = Callable[[int, int, np.ndarray], np.ndarray]


@dataclass
class TrackWindow:
    """Tracks over a span of the segment: frames (T,), uv (T, N, 2), visible (T, N)."""

    frames: np.ndarray
    uv: np.ndarray
    visible: np.ndarray

    @property
    def num_tracks(self) -> int:
        return self.uv.shape[1]


class TrackStore:
    """The growing segment storage both backends keep: `_frames` (T frame indices), `_uv` (≥T, ≥N, 2)
    and `_vis` (≥T, ≥N) preallocated, `_T`/`_N` in use, `_query_local` the row each track was queried on."""

    _frames: list[int]
    _uv: np.ndarray
    _vis: np.ndarray
    _T: int
    _N: int
    _query_local: list[int]

    @property
    def num_tracks(self) -> int:
        return self._N

    @property
    def num_frames(self) -> int:
        return self._T

    def _grow(self, T: int, N: int) -> int | None:
        """Room for T frames × N tracks, doubling (amortised O(1) appends); the new track capacity,
        or None when nothing had to grow."""
        cT, cN = self._uv.shape[:2]
        if T <= cT and N <= cN:
            return None
        nT = max(T, 2 * cT, 16) if T > cT else cT
        nN = max(N, 2 * cN, 64) if N > cN else cN
        uv = np.full((nT, nN, 2), np.nan, dtype=np.float32)
        vis = np.zeros((nT, nN), dtype=bool)
        uv[:cT, :cN], vis[:cT, :cN] = self._uv, self._vis
        self._uv, self._vis = uv, vis
        return nN

    def _append_queries(self, frame_index: int, points: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """New tracks for query points (Q, 2) on the already fed frame `frame_index`, positioned and
        visible there: (that frame's local row, the track ids (Q,), the points as float32)."""
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 2)
        try:
            f = len(self._frames) - 1 - self._frames[::-1].index(int(frame_index))
        except ValueError:
            raise ValueError(f"add_queries: frame {frame_index} was not fed to this segment") from None
        ids = np.arange(self._N, self._N + len(pts))
        self._grow(self._T, self._N + len(pts))
        self._N += len(pts)
        self._uv[f, ids] = pts
        self._vis[f, ids] = True
        self._query_local += [f] * len(ids)
        return f, ids, pts

    def tracks(self) -> TrackWindow:
        return TrackWindow(np.asarray(self._frames), self._uv[: self._T, : self._N].copy(),
                           self._vis[: self._T, : self._N].copy())

    def query_frames(self) -> np.ndarray:
        """(N,) the frame index each track was queried on."""
        fr = np.asarray(self._frames, dtype=int)
        return fr[np.asarray(self._query_local, dtype=int)] if self._query_local else np.zeros(0, dtype=int)


class PointTracker(Protocol):
    window: int
    step: int

    def set_motion_prior(self, prior: MotionPrior | None) -> None:
        """Where static points go under the camera's motion, for trackers that can start from it
        (LK: fast camera motion starts it near the answer); a tracker may ignore it."""
        ...

    def start(self) -> None:
        """Forget the previous segment; the next `feed` is the new segment's first frame."""
        ...

    def feed(self, frame_index: int, gray: np.ndarray,
             occluder: np.ndarray | None = None) -> TrackWindow | None:
        """Append the segment's next frame ((H, W) uint8); returns the window when a chunk completes.

        `occluder` ((H, W) bool, e.g. the dilated hand mask) marks pixels known to hide the scene: a
        point found there is not visible in this frame."""
        ...

    def add_queries(self, frame_index: int, points: np.ndarray) -> np.ndarray:
        """Query points (Q, 2) on an already fed frame; returns their track ids (Q,)."""
        ...

    def flush(self) -> TrackWindow | None:
        """Complete the pending partial chunk (segment close); None when nothing was pending."""
        ...

    def tracks(self) -> TrackWindow:
        """The whole segment so far, every track (backward-tracked parts included)."""
        ...

    def latest(self) -> tuple[int, np.ndarray, np.ndarray] | None:
        """(frame index, uv (N, 2), visible (N,)) of the most recent frame with known positions."""
        ...

    @property
    def num_tracks(self) -> int: ...
