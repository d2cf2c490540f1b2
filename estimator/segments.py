"""Interaction intervals (paper §3.1), online.

The binary hand signal d_t is averaged over the last w_h frames, d̄_t = (1/w_h) Σ_{i=t−w_h+1}^{t} d_i.
A segment opens at the first frame with d̄_t ≥ τ_h and stays open while d̄_t ≥ τ_h. Because the average
lags the hand by up to w_h − 1 frames, the start is moved back by w_h − 1 frames (the front-end's
pre-roll buffer still holds those frames), never before the first frame seen nor into the previous
segment. The segment ends on the last frame with d̄_t ≥ τ_h: the frame at which the average drops is
the first one outside it.

Duration filter (paper: T_min ≤ t_end − t_start ≤ T_max; here in frames, n = t_end − t_start + 1):
- n < T_min at close → `discarded("shorter than T_min")`.
- n > T_max while still open → `discarded("longer than T_max")` on the frame it exceeds T_max, at once,
  so that memory and tracking work stay bounded by T_max frames. The signal is then *suppressed*: no new
  segment opens until d̄_t has dropped below τ_h, because the batch method would have dropped the whole
  interval as one over-long segment, not cut it into pieces.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from estimator.types import SegmentEvent

IDLE, OPEN, SUPPRESSED = "idle", "open", "suppressed"


@dataclass
class SegmenterStep:
    """What the segmenter concluded from one frame."""

    avg: float  # d̄_t
    state: str  # IDLE | OPEN | SUPPRESSED, after this frame
    segment_id: int | None  # the open segment after this frame, if any
    start: int | None  # its (corrected) start frame
    events: list[SegmentEvent] = field(default_factory=list)


class Segmenter:
    """Online hand-signal segmenter. Feed frames in stream order with `update(t, d_t)`."""

    def __init__(self, window: int = 6, threshold: float = 0.5, min_frames: int = 30, max_frames: int = 90):
        if window < 1:
            raise ValueError("window must be >= 1")
        self.window = int(window)
        self.threshold = float(threshold)
        self.min_frames = int(min_frames)
        self.max_frames = int(max_frames)
        self._d: deque[int] = deque(maxlen=self.window)
        self.state = IDLE
        self.segment_id: int | None = None
        self.start: int | None = None
        self._next_id = 0
        self._first_frame: int | None = None
        self._last_end: int | None = None  # last frame that belonged to a previous segment
        self._last_t: int | None = None

    def average(self) -> float:
        # Frames before the stream started count as d = 0 (the sum is always over w_h frames).
        return sum(self._d) / self.window

    def update(self, t: int, d_t: bool) -> SegmenterStep:
        if self._first_frame is None:
            self._first_frame = t
        self._d.append(1 if d_t else 0)
        avg = self.average()
        above = avg >= self.threshold
        events: list[SegmentEvent] = []

        if self.state == IDLE and above:
            start = t - (self.window - 1)
            start = max(start, self._first_frame)
            if self._last_end is not None:
                start = max(start, self._last_end + 1)
            self.segment_id, self.start = self._next_id, start
            self._next_id += 1
            self.state = OPEN
            events.append(SegmentEvent("opened", self.segment_id, start))
        elif self.state == OPEN and not above:
            end = self._last_t if self._last_t is not None else t - 1
            n = end - self.start + 1
            if n < self.min_frames:
                events.append(
                    SegmentEvent("discarded", self.segment_id, self.start, end,
                                 f"shorter than T_min ({n} < {self.min_frames} frames)")
                )
            else:
                events.append(SegmentEvent("closed", self.segment_id, self.start, end))
            self._last_end = end
            self.state, self.segment_id, self.start = IDLE, None, None
        elif self.state == OPEN and t - self.start + 1 > self.max_frames:
            events.append(
                SegmentEvent("discarded", self.segment_id, self.start, t,
                             f"longer than T_max ({t - self.start + 1} > {self.max_frames} frames)")
            )
            self._last_end = t
            self.state, self.segment_id, self.start = SUPPRESSED, None, None
        elif self.state == SUPPRESSED and not above:
            self._last_end = self._last_t if self._last_t is not None else t - 1
            self.state = IDLE

        self._last_t = t
        return SegmenterStep(avg, self.state, self.segment_id, self.start, events)

    def finish(self) -> list[SegmentEvent]:
        """End of stream: an open segment closes on the last frame seen (same duration filter)."""
        if self.state != OPEN or self._last_t is None:
            self.state = IDLE
            return []
        end = self._last_t
        n = end - self.start + 1
        if n < self.min_frames:
            ev = SegmentEvent("discarded", self.segment_id, self.start, end,
                              f"shorter than T_min ({n} < {self.min_frames} frames)")
        else:
            ev = SegmentEvent("closed", self.segment_id, self.start, end)
        self._last_end = end
        self.state, self.segment_id, self.start = IDLE, None, None
        return [ev]
