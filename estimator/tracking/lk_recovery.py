"""Lost-point recovery for `lk.LKTracker`: a point a step lost is looked for again from its last sighting.

A point that fails the step's checks is not dropped at once: for up to `max_gap` frames it is searched
for again from its last sighting, around where its neighbours' motion puts it (its last good patch
matched by ZNCC; on every frame, or on a schedule: `recover_every`), which bridges one-frame glitches
and short occlusions; the frames in between are interpolated and marked not visible (`_accept`).
Points unseen for longer are dropped; fresh queries on later keyframes replace them.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from estimator.tracking.base import TrackStore


def _parabola(a: float, b: float, c: float) -> float:
    """Offset of the vertex of the parabola through (−1, a), (0, b), (1, c), clipped to ±0.5."""
    den = a - 2 * b + c
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0


class Recovery(TrackStore):
    """Recovery over `LKTracker`'s state: `_alive` and `_last` (per track: alive, last local frame seen),
    the frame buffer `_img` and occluders `_occ`."""

    _img: list[np.ndarray]
    _occ: list[np.ndarray | None]
    _shape: tuple[int, int] | None
    _alive: np.ndarray
    _last: np.ndarray
    max_gap: int
    recover_radius: float
    recover_ncc: float
    recover_every: int

    def _accept(self, t: int, ids: np.ndarray, uv: np.ndarray) -> None:
        """Points `ids` found at local frame t; a gap since their last sighting gets interpolated
        positions (not visible: they were not seen there)."""
        if len(ids) == 0:
            return
        last = self._last[ids]
        for g in np.unique(last[last < t - 1]):
            sel = last == g
            a, b = self._uv[g, ids[sel]], uv[sel]
            for r in range(g + 1, t):
                w = (r - g) / (t - g)
                self._uv[r, ids[sel]] = (1 - w) * a + w * b
        self._uv[t, ids] = uv
        self._vis[t, ids] = True
        self._last[ids] = t

    def _neighbour_flow(self, g: int, t: int, ids: np.ndarray) -> np.ndarray | None:
        """Displacement g → t predicted for points `ids` from their k nearest points seen in both frames
        (median: a surface moves coherently), None when fewer than 3 such points exist."""
        both = np.flatnonzero(self._vis[g, : self._N] & self._vis[t, : self._N])
        if len(both) < 3:
            return None
        k = min(6, len(both))
        _, nb = cKDTree(self._uv[g, both]).query(self._uv[g, ids], k=k)
        nb = np.asarray(nb).reshape(len(ids), k)
        disp = self._uv[t, both] - self._uv[g, both]
        return np.median(disp[nb], axis=1)

    def _recover(self, t: int, ids: np.ndarray) -> None:
        """Points lost since their last sighting g < t are searched for again, from frame g, around
        where their neighbours' motion puts them. Most losses are one-frame glitches (aliasing on fine
        print, a window clipped by the hand's edge, JPEG blocks); a 1 % loss per frame would otherwise
        kill half the tracks over a 60-frame interaction. After `max_gap` frames unseen a point is dead."""
        if len(ids) == 0:
            return
        last = self._last[ids]
        dead = ids[t - last > self.max_gap]
        self._alive[dead] = False
        ids, last = ids[t - last <= self.max_gap], last[t - last <= self.max_gap]
        for g in np.unique(last[last < t - 1]):  # the frame after a loss: the loss itself is fresh
            if not self._looks_again(t - g):
                continue
            sel = ids[last == g]
            p1, ok = self._rematch(int(g), t, sel)
            self._accept(t, sel[ok], p1[ok])

    def _looks_again(self, gap: int) -> bool:
        """Whether a point unseen for `gap` frames is looked for in this frame (`recover_every`)."""
        return gap <= self.recover_every or gap % self.recover_every == 0

    def _rematch(self, g: int, t: int, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Search frame t for points `ids` last seen in frame g: their (2r+1)² patch from frame g is
        matched (ZNCC, `cv2.matchTemplate`) within `recover_radius` px of where their neighbours' motion
        g → t puts them, to sub-pixel by a parabola through the peak. Comparing with the last good
        appearance (not with frame t − 1, where the point was hidden) is what lets a point come back
        after an occlusion; a per-point template match costs microseconds, where LK from frame g would
        rebuild both images' pyramids for every distinct g."""
        found = np.zeros(len(ids), dtype=bool)
        out = np.full((len(ids), 2), np.nan, dtype=np.float32)
        guess = self._neighbour_flow(g, t, ids)
        if guess is None:
            return out, found
        r, s = 5, int(np.ceil(self.recover_radius))
        H, W = self._shape
        img_g, img_t, occ = self._img[g], self._img[t], self._occ[t]
        pred = self._uv[g, ids] + guess
        for i, (p0, pp) in enumerate(zip(self._uv[g, ids], pred, strict=True)):
            if not (r + s <= pp[0] < W - r - s - 1 and r + s <= pp[1] < H - r - s - 1):
                continue
            tmpl = cv2.getRectSubPix(img_g, (2 * r + 1, 2 * r + 1), (float(p0[0]), float(p0[1])))
            win = cv2.getRectSubPix(img_t, (2 * (r + s) + 1,) * 2, (float(pp[0]), float(pp[1])))
            res = cv2.matchTemplate(win, tmpl, cv2.TM_CCOEFF_NORMED)
            _, score, _, (mx, my) = cv2.minMaxLoc(res)
            if score < self.recover_ncc:
                continue
            nx, ny = res.shape[1] - 1, res.shape[0] - 1
            dx = _parabola(res[my, mx - 1], res[my, mx], res[my, mx + 1]) if 0 < mx < nx else 0.0
            dy = _parabola(res[my - 1, mx], res[my, mx], res[my + 1, mx]) if 0 < my < ny else 0.0
            q = pp + np.array([mx + dx - s, my + dy - s])
            if occ is not None and occ[int(round(q[1])), int(round(q[0]))]:
                continue
            out[i], found[i] = q, True
        return out, found
