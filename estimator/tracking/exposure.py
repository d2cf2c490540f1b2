"""The camera's exposure, the fraction of the frame interval its shutter is open, estimated online.

Comparing a track's query patch with a frame at equal motion blur (`anchor.AffineAnchors`) needs each
image's blur: its image motion over the frame interval times the exposure. Recordings seldom carry
the exposure time, but the patches tell it. Each side is blurred by the other's kernel, so at the true
exposure both carry the same two kernels; at a wrong one they differ by the excess of one kernel over
the other, and the patches correlate less. On frames where the camera moves enough for the kernels to
matter, the tracks' correlation is taken at every exposure of a grid, averaged over tracks, and summed
over frames; the estimate is the peak of that sum.

The sum leans towards longer exposures where the blur is slight: blurring both sides more also
averages out their noise. There the tracks are insensitive to the exposure, so the bias costs little
(docs/tracking.md gives the figures).
"""

from __future__ import annotations

import numpy as np

GRID = tuple(np.round(np.arange(0.1, 1.0001, 0.1), 2))  # the exposures compared


class ExposureEstimate:
    """Accumulates `add(ncc)` over frames, `ncc` (len(GRID), Q): each track's correlation at each
    exposure, on a frame with at least `min_tracks` tracks aligned at every exposure. From `min_frames`
    such frames on, `value` is the peak of their mean (a parabola through the best grid point and its
    neighbours), refined with every frame added after.

    `wants(motion, n)` says whether a frame whose image motion is `motion` (du, dv) px, with n tracks
    to compare, is to be scored (one alignment per exposure): not below `min_motion` px, where every
    kernel is short and the exposures look alike; once there is a value, every `every`-th such frame
    only, which bounds the cost.
    """

    def __init__(self, min_frames: int = 6, every: int = 4, min_tracks: int = 16, min_motion: float = 4.0,
                 grid: tuple[float, ...] = GRID):
        self.grid = np.asarray(grid, float)
        self.min_frames, self.every = int(min_frames), max(1, int(every))
        self.min_tracks, self.min_motion = int(min_tracks), float(min_motion)
        self._sum = np.zeros(len(self.grid))
        self._n = 0
        self._eligible = 0
        self.value: float | None = None

    def wants(self, motion: np.ndarray, n_tracks: int) -> bool:
        if n_tracks < self.min_tracks or float(np.hypot(*motion)) < self.min_motion:
            return False
        self._eligible += 1
        return self.value is None or self._eligible % self.every == 0

    def add(self, ncc: np.ndarray) -> None:
        ncc = np.asarray(ncc, float)
        both = np.all(np.isfinite(ncc), axis=0)  # the same tracks at every exposure
        if both.sum() < self.min_tracks:
            return
        self._sum += ncc[:, both].mean(axis=1)
        self._n += 1
        if self._n >= self.min_frames:
            self.value = self._peak(self._sum / self._n)

    @property
    def frames_used(self) -> int:
        return self._n

    def _peak(self, s: np.ndarray) -> float:
        i = int(np.argmax(s))
        if 0 < i < len(s) - 1:
            den = s[i - 1] - 2 * s[i] + s[i + 1]
            if den < 0:
                step = self.grid[i + 1] - self.grid[i]
                return float(self.grid[i] + step * np.clip(0.5 * (s[i - 1] - s[i + 1]) / den, -0.5, 0.5))
        return float(self.grid[i])
