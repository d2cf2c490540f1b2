"""Data passed between the estimator's stages and out to the sinks (all numpy, no I/O)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

REVOLUTE, PRISMATIC = "revolute", "prismatic"


class Evidence(StrEnum):
    """What a joint was estimated from; the results JSON carries the value."""

    TRACKS = "tracks"  # the part's tracked points
    HAND = "hand"  # the hand's trajectory while it grasps (the part's tracks gave none, or not the part's)


class Failure(StrEnum):
    """Why a closed segment got no joint; the results JSON carries the value."""

    TOO_FEW_TRACKS = "too_few_tracks"  # fewer than `graph.min_tracks` dynamic tracks visible together
    NO_DEPTH = "no_depth"  # the dynamic tracks never had valid depth
    TOO_FEW_FRAMES = "too_few_frames"  # fewer than `graph.min_frames` frames with well-spread tracks
    NO_MOTION = "no_motion"  # the part did not move beyond the noise
    NUMERICAL = "numerical"  # the solver broke down


@dataclass
class SegmentEvent:
    """An interaction segment opened, closed or was discarded (frame indices, inclusive)."""

    kind: str  # "opened" | "closed" | "discarded"
    segment_id: int
    start: int
    end: int | None = None
    reason: str = ""


@dataclass
class WorldTracks:
    """The 3-D evidence of one segment so far: T frames (segment order) × N tracks.

    Arrays only grow while the segment is open: new frames append rows, new queries append columns
    (their earlier rows filled by backward tracking where possible). `dynamic` is the current
    static/outlier/reliability verdict per track; a sink colours by it, the back-end uses only those.
    At the segment's close it also holds the part's tracks with no depth in any frame (`visible` all
    False), which the final refinement uses through their pixels `uv`.
    """

    segment_id: int
    frames: np.ndarray  # (T,) int frame indices
    p_w: np.ndarray  # (T, N, 3) float64 points in the world frame
    visible: np.ndarray  # (T, N) bool: tracked, not occluded and with valid depth
    track_ids: np.ndarray  # (N,) int, stable within the segment
    dynamic: np.ndarray  # (N,) bool
    hand_w: np.ndarray | None = None  # (T, 3) the hand's grasp point per frame (NaN: none), for the hand cue
    face: np.ndarray | None = None  # (4,) plane (n, offset) the part rests flush with (hand cue, rest-plane landmarks)
    uv: np.ndarray | None = None  # (T, N, 2) tracked pixels (NaN: not tracked), for reprojection factors
    T_wc: np.ndarray | None = None  # (T, 4, 4) camera poses (NaN: unknown)
    K: np.ndarray | None = None  # (3, 3) intrinsics


@dataclass
class JointEstimate:
    """A 1-DoF joint: twist ξ = (ω, v) with the gauge fixed (‖ω‖ = 1 revolute, ω = 0 and ‖v‖ = 1
    prismatic), the configuration θ per frame, axis and a point on it in the world frame."""

    type: str  # REVOLUTE | PRISMATIC
    axis: np.ndarray  # (3,) unit
    origin: np.ndarray  # (3,) point on the axis (revolute: ω×v/‖ω‖², closest to the anchor)
    twist: np.ndarray  # (6,) (ω, v)
    thetas: np.ndarray  # (M,) rad or m, θ per frame relative to the anchor frame
    axis_sigma_deg: float = float("nan")  # 1-σ of the axis direction from the marginal covariance
    num_tracks: int = 0
    frame: int = -1  # the stream frame at which this estimate was made
    # Rows of `thetas` that the part's poses (a final estimate from tracks) or the hand's points (one
    # from the hand) observed; the others are interpolated or held. None: not known.
    posed: np.ndarray | None = None

    @property
    def theta_range(self) -> tuple[float, float]:
        return (float(np.min(self.thetas)), float(np.max(self.thetas))) if len(self.thetas) else (0.0, 0.0)


@dataclass
class ArticulationResult:
    """The result of one closed segment: its joint, or why it has none (`failure`); `to_json` is its
    record in the results JSON (docs/formats.md)."""

    id: int
    segment: tuple[int, int]
    joint: JointEstimate | None
    status: str = "ok"  # "ok" | "failed: <reason>", the reason in words
    failure: Failure | None = None  # set exactly when the joint is None
    evidence: Evidence | None = None  # set exactly when there is a joint
    object_id: int = -1
    num_tracks: int = 0
    first_estimate_frame: int = -1

    def to_json(self) -> dict:
        j = self.joint
        nan3 = [float("nan")] * 3
        return {
            "id": self.id,
            "object_id": self.object_id,
            "segment": [int(self.segment[0]), int(self.segment[1])],
            "type": j.type if j else None,
            "axis": j.axis.tolist() if j else nan3,
            "origin": j.origin.tolist() if j else nan3,
            "twist": j.twist.tolist() if j else [float("nan")] * 6,
            "theta_range": list(j.theta_range) if j else [0.0, 0.0],
            # θ at the segment's first and last frame, in theta_range's reference: a later interaction
            # with the same object starts where this one ended (streamer/export.py chains them)
            "theta_start": float(j.thetas[0]) if j and len(j.thetas) else 0.0,
            "theta_end": float(j.thetas[-1]) if j and len(j.thetas) else 0.0,
            "num_tracks": int(self.num_tracks),
            "axis_sigma_deg": float(j.axis_sigma_deg) if j else float("nan"),
            "first_estimate_frame": int(self.first_estimate_frame),
            "status": self.status,
            "failure": None if self.failure is None else self.failure.value,
            "evidence": None if self.evidence is None else self.evidence.value,
        }


@dataclass(frozen=True)
class FrontEndOutput:
    """What the front-end found in one frame: the hand, the segment, the tracks.

    Frozen: a sink or a bench may keep it, and nothing downstream changes it. The arrays are the
    front-end's own copies; they are not written to after the output is made."""

    frame: int
    timestamp: float
    hand_mask: np.ndarray | None = None  # (H, W) bool
    hand_raw: float = 0.0  # d_t
    hand_avg: float = 0.0  # moving average over w_h
    hand_threshold: float = 0.5
    hand_contact: bool | None = None  # c_t (contact mode; None: not told)
    segment_id: int | None = None  # the open segment, if any
    events: tuple[SegmentEvent, ...] = ()
    tracks_uv: np.ndarray | None = None  # (N, 2) pixels in this frame, for the open segment
    tracks_visible: np.ndarray | None = None  # (N,) bool
    tracks_dynamic: np.ndarray | None = None  # (N,) bool
    track_ids: np.ndarray | None = None  # (N,)
    world: WorldTracks | None = None  # set on chunk updates
    closed_tracks: WorldTracks | None = None  # final filtered + smoothed tracks of a segment closed now
    timings_ms: dict[str, float] = field(default_factory=dict)  # per front-end stage
    used_for_estimation: bool = True  # False when the frame had no pose


@dataclass(frozen=True)
class BackEndOutput:
    """What the back-end made of a front-end output: the live estimate and the segments finished."""

    estimate: JointEstimate | None = None  # live estimate of the open segment, set on chunk updates
    results: tuple[ArticulationResult, ...] = ()  # segments finished this frame
    ms: float = 0.0  # the back-end's time on this output


@dataclass(frozen=True)
class StepOutput:
    """Everything the estimator knows after one frame; what a sink shows.

    The two halves come from different stages (`front` from `FrontEnd`, `back` from the back-end), so
    each consumer reads the half it needs. The names every sink uses are also readable here."""

    front: FrontEndOutput
    back: BackEndOutput = BackEndOutput()

    @property
    def frame(self) -> int:
        return self.front.frame

    @property
    def timestamp(self) -> float:
        return self.front.timestamp

    @property
    def segment_id(self) -> int | None:
        return self.front.segment_id

    @property
    def events(self) -> tuple[SegmentEvent, ...]:
        return self.front.events

    @property
    def world(self) -> WorldTracks | None:
        return self.front.world

    @property
    def closed_tracks(self) -> WorldTracks | None:
        return self.front.closed_tracks

    @property
    def estimate(self) -> JointEstimate | None:
        return self.back.estimate

    @property
    def results(self) -> tuple[ArticulationResult, ...]:
        return self.back.results

    @property
    def timings_ms(self) -> dict[str, float]:
        """The front-end's stages, then "backend"."""
        return {**self.front.timings_ms, "backend": self.back.ms}
