"""The online front-end: ArtiPoint's hands-to-tracks stages for one frame at a time.

    frame → hand mask → d_t, d̄_t (and the contact c_t) → segment events → (inside a segment) tracking, keyframe queries
          → on chunk updates: lifting to the world, filters, smoothing → `FrontEndOutput.world`
          → on segment close: the final filtered and smoothed tracks → `FrontEndOutput.closed_tracks`

Memory is bounded by the interaction, not the stream: a pre-roll ring buffer of w_h frames (a segment's
start is moved back by w_h − 1 frames, so those frames must still be at hand when it opens), and while a
segment is open its frame buffer (grey pyramid in the tracker; depth in millimetres, pose, intrinsics
here) — at most T_max frames, since the segmenter drops longer segments as soon as they exceed T_max.

A frame without a pose (T_wc None) is still tracked in 2-D, so tracks survive it, but none of its points
is lifted: it is shown, not used for estimation.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from estimator.config import EstimatorConfig
from estimator.filtering import filter_tracks, pixel_tracks
from estimator.frame import Frame
from estimator.handcue import grasp_face, hand_point
from estimator.hands import HandDetector, hand_contact, hand_signal
from estimator.lifting import backproject, lift, project, sample_depth, transform
from estimator.queries import MaskSource, QuerySelector, make_mask_source
from estimator.segments import Segmenter
from estimator.smoothing import smooth_tracks
from estimator.tracking.base import PointTracker
from estimator.types import FrontEndOutput, WorldTracks

STAGES = ("hands", "segments", "tracking", "queries", "lifting", "filtering", "frontend")


@dataclass
class _Pre:
    """A frame in the pre-roll ring: everything a segment needs if it turns out to start here."""

    frame: Frame
    gray: np.ndarray
    hand: np.ndarray  # (H, W) bool


@dataclass
class _Rec:
    """A frame of the open segment, compact: what lifting needs later (backward-tracked rows)."""

    index: int
    depth_mm: np.ndarray  # (H, W) uint16
    K: np.ndarray
    T_wc: np.ndarray | None
    hand_w: np.ndarray  # (3,) the hand's grasp point in the world (NaN: none or hand cue off)


@dataclass
class _Segment:
    id: int
    start: int
    recs: list[_Rec] = field(default_factory=list)
    p_w: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    vis3: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    T_done: int = 0  # rows × columns already lifted
    N_done: int = 0
    dynamic: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    world: WorldTracks | None = None


def _depth_mm(depth: np.ndarray) -> np.ndarray:
    """The segment buffer keeps depth as uint16 mm (half the memory). NaN → 0 (invalid); +inf saturates
    to 65.5 m, beyond any depth.max, so it is invalid too. One pass each in C, a fraction of the cost of
    numpy's nan_to_num/rint/clip."""
    m = np.asarray(depth, dtype=np.float32) * np.float32(1000.0)
    cv2.patchNaNs(m, 0)
    return np.clip(m + 0.5, 0, 65535, out=m).astype(np.uint16)


class FrontEnd:
    def __init__(self, cfg: EstimatorConfig, hands: HandDetector, tracker: PointTracker,
                 mask_source: MaskSource | None = None):
        self.cfg = cfg
        self.hands = hands
        self.tracker = tracker
        self.segmenter = Segmenter(cfg.hands.window, cfg.hands.threshold, cfg.segments.min_frames,
                                   cfg.segments.max_frames, cfg.segments.mode, cfg.segments.release)
        mask_source = mask_source or make_mask_source(cfg.queries, cfg.depth.min, cfg.depth.max, cfg.models.device)
        self.selector = QuerySelector(cfg.queries, cfg.hands.dilate_kernel, cfg.depth.min, cfg.depth.max,
                                      mask_source=mask_source)
        k = max(1, int(cfg.hands.dilate_kernel))
        self._dilate = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        self._ring: deque[_Pre] = deque(maxlen=max(1, cfg.hands.window))
        self._seg: _Segment | None = None
        self._timing: dict[str, float] = {}
        tracker.set_motion_prior(self._camera_flow)  # where static points go: poses and depth of the segment

    # -- per frame --------------------------------------------------------------------------------
    def step(self, frame: Frame) -> FrontEndOutput:
        t0 = time.perf_counter()
        self._timing = dict.fromkeys(STAGES, 0.0)
        mask = np.asarray(self.hands(frame), dtype=bool)
        t1 = time.perf_counter()
        d_t = hand_signal(mask, self.cfg.hands.min_area, self.cfg.hands.min_reach)
        c_t = None
        if d_t and self.cfg.segments.mode == "contact":
            c_t = hand_contact(mask, frame.depth, frame.K, self.cfg.depth.min, self.cfg.depth.max)
        st = self.segmenter.update(frame.index, d_t, c_t)
        t2 = time.perf_counter()
        self._timing["hands"] = (t1 - t0) * 1e3
        self._timing["segments"] = (t2 - t1) * 1e3
        gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        pre = _Pre(frame, gray, mask)
        self._ring.append(pre)
        world = closed = None
        handled = False
        for ev in st.events:
            if ev.kind == "opened":
                world = self._open(ev.segment_id, ev.start) or world
                handled = True
            elif ev.kind == "closed":
                closed = self._close()
            elif ev.kind == "discarded":
                self._drop()
        if self._seg is not None and not handled:
            world = self._advance(pre) or world
        tracks = self._current(frame.index) if self._seg is not None else {}
        self._timing["frontend"] = (time.perf_counter() - t0) * 1e3
        return FrontEndOutput(frame=frame.index, timestamp=frame.timestamp, hand_mask=mask, hand_raw=float(d_t),
                              hand_avg=float(st.avg), hand_threshold=self.cfg.hands.threshold, hand_contact=c_t,
                              segment_id=st.segment_id, events=tuple(st.events), **tracks, world=world,
                              closed_tracks=closed, timings_ms=dict(self._timing),
                              used_for_estimation=frame.T_wc is not None)

    def finish(self) -> list[FrontEndOutput]:
        """End of stream: close a segment still open (same duration filter as a close). Returns the
        outputs this produces (none when no segment was open)."""
        events = self.segmenter.finish()
        if not events:
            return []
        last = self._ring[-1].frame if self._ring else None
        closed = None
        for ev in events:
            if ev.kind == "closed":
                closed = self._close()
            else:
                self._drop()
        return [FrontEndOutput(frame=last.index if last else -1, timestamp=last.timestamp if last else 0.0,
                               events=tuple(events), closed_tracks=closed)]

    # -- segment life -----------------------------------------------------------------------------
    def _open(self, seg_id: int, start: int) -> WorldTracks | None:
        """Start segment `seg_id`; the world tracks of the last chunk its pre-roll completed, if any."""
        self.tracker.start()
        self._seg = _Segment(seg_id, start)
        world = None
        # Replay the pre-roll from the corrected start: tracking really begins at t_start.
        for pre in [p for p in self._ring if p.frame.index >= start]:
            world = self._advance(pre) or world
        return world

    def _drop(self) -> None:
        self._seg = None
        self.tracker.start()

    def _close(self) -> WorldTracks | None:
        seg = self._seg
        if seg is None:
            return None
        tt = time.perf_counter()
        self.tracker.flush()
        self._timing["tracking"] += (time.perf_counter() - tt) * 1e3
        world = self._update_world(final=True)
        self._seg = None
        self.tracker.start()
        return world

    def _advance(self, pre: _Pre) -> WorldTracks | None:
        """Feed one frame to the open segment; its world tracks when the frame completed a chunk."""
        seg = self._seg
        f = pre.frame
        depth_mm, K = _depth_mm(f.depth), np.asarray(f.K, dtype=float)
        T_wc = None if f.T_wc is None else np.asarray(f.T_wc, dtype=float)
        hand_w = np.full(3, np.nan)
        if self.cfg.graph.hand_cue and T_wc is not None and pre.hand.any():
            hand_w = hand_point(pre.hand, depth_mm, K, T_wc, self.cfg.depth.min, self.cfg.depth.max)
        seg.recs.append(_Rec(f.index, depth_mm, K, T_wc, hand_w))
        occ = cv2.dilate(pre.hand.astype(np.uint8), self._dilate).astype(bool) if pre.hand.any() else None
        tt = time.perf_counter()
        chunk = self.tracker.feed(f.index, pre.gray, occluder=occ)
        tq = time.perf_counter()
        self._timing["tracking"] += (tq - tt) * 1e3
        local = len(seg.recs) - 1
        if local % self.cfg.queries.keyframe_stride == 0 and pre.hand.any():
            budget = self.cfg.queries.max_queries - self.tracker.num_tracks
            latest = self.tracker.latest()
            existing = None
            if latest is not None and latest[0] == f.index:
                existing = latest[1][latest[2]]
            q = self.selector.select(f, pre.gray, pre.hand, budget, existing)
            tq2 = time.perf_counter()
            self._timing["queries"] += (tq2 - tq) * 1e3
            if len(q.points):
                self.tracker.add_queries(f.index, q.points)
            self._timing["tracking"] += (time.perf_counter() - tq2) * 1e3
        return self._update_world(final=False) if chunk is not None else None

    def _camera_flow(self, frame_a: int, frame_b: int, uv: np.ndarray) -> np.ndarray:
        """Where pixels uv of segment frame a would be in frame b if the scene were static: lifted with
        a's depth and pose, moved into b's camera, projected. NaN without depth or poses."""
        seg = self._seg
        out = np.full((len(uv), 2), np.nan)
        if seg is None or not seg.recs:
            return out
        first, n = seg.recs[0].index, len(seg.recs)
        ia, ib = frame_a - first, frame_b - first
        ra = seg.recs[ia] if 0 <= ia < n else None
        rb = seg.recs[ib] if 0 <= ib < n else None
        if ra is None or rb is None or ra.index != frame_a or rb.index != frame_b:  # skipped frames: search
            by = {r.index: r for r in seg.recs}
            ra, rb = by.get(frame_a), by.get(frame_b)
        if ra is None or rb is None or ra.T_wc is None or rb.T_wc is None:
            return out
        d = self.cfg.depth
        z, ok = sample_depth(ra.depth_mm, uv, d.min, d.max, scale=1e-3)
        if np.any(ok):
            p_w = transform(ra.T_wc, backproject(uv[ok], z[ok], ra.K))
            uv_b, z_b = project(rb.K, transform(np.linalg.inv(rb.T_wc), p_w))
            uv_b[z_b <= 0] = np.nan
            out[ok] = uv_b
        return out

    # -- 3-D evidence -----------------------------------------------------------------------------
    def _lift_rows(self, seg: _Segment, uv: np.ndarray, vis: np.ndarray, rows, cols: slice) -> None:
        d = self.cfg.depth
        for r in rows:
            rec = seg.recs[r]
            p, v = lift(uv[r, cols], vis[r, cols], rec.depth_mm, rec.K, rec.T_wc, d.min, d.max,
                        depth_scale=1e-3)
            seg.p_w[r, cols] = p
            seg.vis3[r, cols] = v

    def _update_world(self, final: bool) -> WorldTracks | None:
        seg = self._seg
        tl = time.perf_counter()
        tw = self.tracker.tracks()
        T, N = tw.uv.shape[:2]
        if T != len(seg.recs):
            raise RuntimeError(f"tracker holds {T} frames, the segment {len(seg.recs)}")
        # Grow the 3-D arrays, then lift what is new: new columns on every row (backward tracking
        # filled old rows of new queries), and every column on the rows the tracker may have revised
        # (its last window; for LK only rows after the previous update change).
        p_w = np.full((T, N, 3), np.nan)
        vis3 = np.zeros((T, N), dtype=bool)
        p_w[: seg.p_w.shape[0], : seg.p_w.shape[1]] = seg.p_w
        vis3[: seg.vis3.shape[0], : seg.vis3.shape[1]] = seg.vis3
        seg.p_w, seg.vis3 = p_w, vis3
        revised_from = max(0, min(seg.T_done, T - self.tracker.window))
        if seg.N_done < N:
            self._lift_rows(seg, tw.uv, tw.visible, range(0, revised_from), slice(seg.N_done, N))
        self._lift_rows(seg, tw.uv, tw.visible, range(revised_from, T), slice(0, N))
        seg.T_done, seg.N_done = T, N
        tf = time.perf_counter()
        self._timing["lifting"] += (tf - tl) * 1e3
        fcfg = self.cfg.filter
        uv2 = np.where(tw.visible[..., None], tw.uv, np.nan)
        res = filter_tracks(seg.p_w, seg.vis3, uv2, fcfg)
        keep = res.keep
        out_p = seg.p_w.copy()
        if np.any(keep):
            out_p[:, keep] = smooth_tracks(seg.p_w[:, keep], seg.vis3[:, keep], fcfg.lambda_vel,
                                           fcfg.lambda_jerk)
        T_wc = np.array([np.full((4, 4), np.nan) if r.T_wc is None else r.T_wc for r in seg.recs])
        K = seg.recs[0].K
        dynamic = keep.copy()
        if final and np.any(keep):  # the part's pixels without depth: used by the final refinement only
            dynamic |= pixel_tracks(seg.p_w, uv2, seg.vis3, keep, T_wc, K, fcfg)
        seg.dynamic = dynamic
        self._timing["filtering"] += (time.perf_counter() - tf) * 1e3
        hand_w = np.array([r.hand_w for r in seg.recs])
        face = None
        if final:
            face = grasp_face(hand_w, [(r.depth_mm, r.K, r.T_wc) for r in seg.recs], self.cfg.depth.min,
                              self.cfg.depth.max)
        seg.world = WorldTracks(seg.id, np.array([r.index for r in seg.recs]), out_p, seg.vis3.copy(),
                                np.arange(N), dynamic, hand_w, face, uv2, T_wc, K)
        return seg.world

    def _current(self, index: int) -> dict[str, np.ndarray]:
        """The open segment's tracks in frame `index` (the `tracks_*` fields of the output), copied."""
        latest = self.tracker.latest()
        if latest is None or latest[0] != index:
            return {}
        _, uv, vis = latest
        N = len(uv)
        dyn = np.zeros(N, dtype=bool)
        dyn[: len(self._seg.dynamic)] = self._seg.dynamic[:N]
        return {"tracks_uv": np.asarray(uv, dtype=np.float32).copy(),
                "tracks_visible": np.asarray(vis, dtype=bool).copy(),
                "tracks_dynamic": dyn, "track_ids": np.arange(N)}
