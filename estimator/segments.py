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

That is the paper's rule (`segments.mode=paper`). It takes the hand's visibility for the interaction, so
a hand that lets go and stays in view joins the next interaction to this one, and the joined interval is
dropped past T_max; a hand that never leaves the view yields nothing. `segments.mode=contact` (the
default) also follows the contact signal c_t (`hands.base.hand_contact`: whether the hand's tip is at a
surface or in free space), averaged over w_h like d_t into c̄_t; the hand touches while c̄_t ≥ τ_h:
- an open segment in which the hand has touched closes once it has not touched for `release` frames (its
  end: the frame before) and is T_min long, and the segmenter waits, RELEASED, while the hand stays in
  view. `release` is longer than a hand takes to leave the view after letting go, so an interaction whose
  hand leaves closes by the rule above, as before;
- a RELEASED segmenter opens the next segment when the hand touches again (start moved back by w_h − 1
  frames as above), and goes IDLE when the hand leaves;
- past T_max the segment is discarded as above, then the segmenter waits for the hand to let go (while it
  touches) and for the next touch (RELEASED), instead of for the hand to leave.
A frame whose contact cannot be told (c_t None: no depth around the hand, as on glass) repeats the last
value, so where contact is never seen the rule is the paper's.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from estimator.types import SegmentEvent

IDLE, OPEN, SUPPRESSED, RELEASED = "idle", "open", "suppressed", "released"
MODES = ("paper", "contact")


@dataclass
class SegmenterStep:
    """What the segmenter concluded from one frame."""

    avg: float  # d̄_t
    state: str  # IDLE | OPEN | SUPPRESSED | RELEASED, after this frame
    segment_id: int | None  # the open segment after this frame, if any
    start: int | None  # its (corrected) start frame
    events: list[SegmentEvent] = field(default_factory=list)


class Segmenter:
    """Online hand-signal segmenter. Feed frames in stream order with `update(t, d_t, c_t)`."""

    def __init__(self, window: int = 6, threshold: float = 0.5, min_frames: int = 30, max_frames: int = 90,
                 mode: str = "paper", release: int = 20):
        if window < 1:
            raise ValueError("window must be >= 1")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}")
        self.mode = mode
        self.release = int(release)
        self._c: deque[int] = deque(maxlen=int(window))
        self._touched = False  # the hand has touched in the open segment
        self._untouched = 0  # frames since it last touched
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

    def _touching(self, c_t: bool | None) -> bool:
        if self.mode != "contact":
            return False
        self._c.append(self._c[-1] if c_t is None and self._c else int(bool(c_t)))
        return sum(self._c) / self.window >= self.threshold

    def _open(self, t: int, events: list[SegmentEvent], touching: bool) -> None:
        start = t - (self.window - 1)
        start = max(start, self._first_frame)
        if self._last_end is not None:
            start = max(start, self._last_end + 1)
        self.segment_id, self.start = self._next_id, start
        self._next_id += 1
        self.state = OPEN
        self._touched, self._untouched = touching, 0
        events.append(SegmentEvent("opened", self.segment_id, start))

    def update(self, t: int, d_t: bool, c_t: bool | None = None) -> SegmenterStep:
        """One frame: d_t the hand signal, c_t the contact signal (read in `mode="contact"` only; None:
        cannot be told)."""
        if self._first_frame is None:
            self._first_frame = t
        self._d.append(1 if d_t else 0)
        avg = self.average()
        above = avg >= self.threshold
        touching = self._touching(c_t)
        events: list[SegmentEvent] = []
        if self.state == OPEN:
            self._touched |= touching
            self._untouched = 0 if touching else self._untouched + 1

        if self.state == IDLE and above:
            self._open(t, events, touching)
        elif self.state == RELEASED and not above:
            self.state = IDLE
        elif self.state == RELEASED and touching:
            self._open(t, events, touching)
        elif self.state == OPEN and not above:
            events.append(self._end(self._last_t if self._last_t is not None else t - 1, IDLE))
        elif self.state == OPEN and t - self.start + 1 > self.max_frames:
            events.append(
                SegmentEvent("discarded", self.segment_id, self.start, t,
                             f"longer than T_max ({t - self.start + 1} > {self.max_frames} frames)")
            )
            self._last_end = t
            self.state = SUPPRESSED if self.mode == "paper" or touching else RELEASED
            self.segment_id, self.start = None, None
        elif (self.state == OPEN and self._touched and self._untouched >= self.release
              and t - self.start >= self.min_frames):
            events.append(self._end(t - 1, RELEASED))
        elif self.state == SUPPRESSED and not above:
            self._last_end = self._last_t if self._last_t is not None else t - 1
            self.state = IDLE
        elif self.state == SUPPRESSED and self.mode == "contact" and not touching:
            self._last_end = t
            self.state = RELEASED

        self._last_t = t
        return SegmenterStep(avg, self.state, self.segment_id, self.start, events)

    def finish(self) -> list[SegmentEvent]:
        """End of stream: an open segment closes on the last frame seen (same duration filter)."""
        if self.state != OPEN or self._last_t is None:
            self.state = IDLE
            return []
        return [self._end(self._last_t, IDLE)]

    def _end(self, end: int, state: str) -> SegmentEvent:
        """Close the open segment on frame `end` (duration filter: shorter than T_min is discarded)."""
        n = end - self.start + 1
        if n < self.min_frames:
            ev = SegmentEvent("discarded", self.segment_id, self.start, end,
                              f"shorter than T_min ({n} < {self.min_frames} frames)")
        else:
            ev = SegmentEvent("closed", self.segment_id, self.start, end)
        self._last_end = end
        self.state, self.segment_id, self.start = state, None, None
        return ev
