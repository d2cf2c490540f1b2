"""ArtiStream: ArtiPoint's stages as one streaming estimator, one call per frame.

    front-end (hands → segments → queries → tracking → lifting → filtering)
        → every chunk: incremental iSAM2 update of the open segment's joint (live estimate)
        → at segment close: batch refinement on the smoothed tracks → result → per-object fusion
"""

from __future__ import annotations

import time

import numpy as np

from estimator.backend import ObjectFusion, SegmentEstimator
from estimator.config import EstimatorConfig
from estimator.exclusion import dilate, exclusion_mask, part_region
from estimator.frame import Frame
from estimator.frontend import FrontEnd
from estimator.hands import make_hand_detector
from estimator.tracking import make_tracker
from estimator.types import ArticulationResult, BackEndOutput, FrontEndOutput, JointEstimate, StepOutput

REGION_MEMORY = 3  # frames


class ArtiStream:
    def __init__(self, cfg: EstimatorConfig, frontend: FrontEnd):
        self.cfg = cfg
        self.frontend = frontend
        self.fusion = ObjectFusion(cfg.fusion)
        self.results: list[ArticulationResult] = []
        self.estimate: JointEstimate | None = None  # the open segment's latest live estimate
        self._live: dict[int, SegmentEstimator] = {}
        self._last: FrontEndOutput | None = None
        self._last_frame: Frame | None = None
        self._region: tuple[int | None, int, np.ndarray] | None = None  # (segment, frame, part region)

    @classmethod
    def from_config(cls, cfg: EstimatorConfig | None = None, has_hand_masks: bool = False) -> ArtiStream:
        """The estimator `cfg` describes (default: the shipped defaults); `has_hand_masks`: frames carry
        ground-truth hand masks, which `hands.detector=auto` then uses."""
        cfg = cfg or EstimatorConfig()
        hands = make_hand_detector(cfg.hands.detector, has_hand_masks, cfg=cfg)
        return cls(cfg, FrontEnd(cfg, hands, make_tracker(cfg.tracking, cfg.models.device)))

    def step(self, frame: Frame) -> StepOutput:
        front = self.frontend.step(frame)
        self._last, self._last_frame = front, frame
        return StepOutput(front, self._backend(front))

    def finish(self) -> list[StepOutput]:
        """End of stream: a segment still open is closed (and kept if it is long enough)."""
        return [StepOutput(front, self._backend(front)) for front in self.frontend.finish()]

    def exclusion_mask(self, grow: bool = False) -> np.ndarray | None:
        """The first of `exclusion_masks`: all the pixels odometry should ignore."""
        masks = self.exclusion_masks(grow)
        return None if masks is None else masks[0]

    def exclusion_masks(self, grow: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
        """Pixels odometry must not trust in the next frame: the hand and the moving part, as seen in
        the last frame (`estimator.exclusion`; `grow`: the part's plane region, not only the hull of its
        tracked points). Computed on demand: only odometry asks for it (with `grow`, the answer depends
        on which earlier frames asked: the region memory below).

        The hull is of all the open segment's tracked points (the queries on the objects the hand
        touches), not only those the filter has found dynamic: the filter needs the part to have moved
        for a while, and the part drags the odometry from its first moving frame.
        A frame whose few tracks give no plane (tracks lost on a turning door, new queries not yet
        placed) keeps the last region found in the same segment for up to REGION_MEMORY frames.
        Returns (mask, core): the core is the hand and the hull alone, which odometry ignores even
        when the region leaves it too little to align on (`streamer.poses.Exclusion.core`)."""
        out, frame = self._last, self._last_frame
        if out is None or out.hand_mask is None:
            return None
        region = None
        if grow and frame is not None and out.tracks_uv is not None:
            d = self.cfg.depth
            region = part_region(out.tracks_uv, out.tracks_dynamic, frame.depth, frame.K, d.min, d.max)
            last = self._region
            if region is not None:
                self._region = (out.segment_id, out.frame, region)
            elif last is not None and last[0] == out.segment_id and out.frame - last[1] <= REGION_MEMORY:
                region = last[2]
        core = exclusion_mask(out.hand_mask, out.tracks_uv)
        return (core if region is None else core | dilate(region)), core

    def _backend(self, front: FrontEndOutput) -> BackEndOutput:
        """The back-end's step on one front-end output: the live estimate on a chunk update, the
        result of a segment closed now."""
        t0 = time.perf_counter()
        estimate, results = None, ()
        for event in front.events:
            if event.kind == "discarded":
                self._live.pop(event.segment_id, None)
            if event.kind in ("discarded", "opened"):
                self.estimate = None
        if front.world is not None:
            sid = front.world.segment_id
            if sid not in self._live:
                self._live[sid] = SegmentEstimator(self.cfg.graph, sid)
            estimate = self._live[sid].update(front.world, front.frame)
            self.estimate = estimate or self.estimate
        if front.closed_tracks is not None:
            sid = front.closed_tracks.segment_id
            estimator = self._live.pop(sid, None) or SegmentEstimator(self.cfg.graph, sid)
            result = estimator.finalize(front.closed_tracks)
            if result.failure is None:
                self.fusion.add(result)
            self.results.append(result)
            self.estimate, results = None, (result,)
        return BackEndOutput(estimate, results, (time.perf_counter() - t0) * 1e3)
