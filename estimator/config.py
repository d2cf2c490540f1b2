"""Typed configuration of the estimator. Defaults are the paper's and the authors' release.

Each section is a dataclass; `field(metadata=...)` carries the validation rules (`choices`, `min`,
`max`, a `pattern` a string must match and what it `means`) that `streamer.config` enforces when it
reads YAML files and `key=value` overrides.
"""

from __future__ import annotations

from dataclasses import dataclass, field


def _f(default, help="", **rules):  # noqa: A002 - `help` as in argparse
    """A config field: its default, a one-line help and validation rules (choices, min, max)."""
    return field(default=default, metadata={"help": help, **rules})


@dataclass
class HandsConfig:
    detector: str = _f("auto", choices=("auto", "oracle", "skin", "deeplab"),
                       help="hand detector: auto (ground-truth masks when the sequence has them, else deeplab "
                       "when hands.checkpoint is set, else skin) | oracle | skin | deeplab")
    checkpoint: str = _f("", help="DeepLabV3 hand-segmentation checkpoint (the authors' Lightning .ckpt or a "
                         "plain state dict); empty: deeplab unavailable")
    cpu_stride: int = _f(5, min=1, help="on CPU the learned hand model runs on every N-th frame, its mask held "
                         "in between (on CUDA: every frame)")
    window: int = _f(6, min=1, help="w_h: moving-average window of the binary hand signal d_t")
    threshold: float = _f(0.5, min=0.0, max=1.0, help="tau_h: a segment is open while avg(d_t) >= tau_h")
    dilate_kernel: int = _f(5, min=1, help="dilation of the hand mask (px) before excluding hand pixels")
    min_area: float = _f(0.002, min=0.0, max=1.0, help="fraction of the image a mask must cover for d_t=1")
    min_reach: float = _f(0.2, min=0.0, max=0.5,
                          help="d_t=1 needs the hand this far in from the image border (fraction of the "
                          "shorter side): a forearm resting at the edge is no interaction")


@dataclass
class SegmentsConfig:
    min_frames: int = _f(30, min=1, help="T_min: shorter segments are discarded")
    max_frames: int = _f(90, min=2, help="T_max: longer segments are discarded")
    mode: str = _f("contact", choices=("paper", "contact"),
                   help="paper: a segment is the hand's visibility | contact: also split where the hand lets go "
                   "of the part and stays in view, and wait for its next touch")
    release: int = _f(20, min=1, help="contact mode: frames without contact after which a segment closes "
                      "(longer than a hand takes to leave the view after letting go)")


@dataclass
class QueriesConfig:
    mask_source: str = _f("depth", choices=("depth", "mobilesam"), help="object masks near the hand")
    dist_thresh: float = _f(0.2, min=0.0, help="m: object pixels within this depth of the hand")
    max_feat_points: int = _f(30, min=1, help="GFTT corners per object mask and keyframe")
    max_queries: int = _f(1500, min=1, help="queries per segment")
    keyframe_stride: int = _f(2, min=1, help="frames between query keyframes")
    prompt_points: int = _f(25, min=1, help="prompt grid around the hand (a square number)")
    sam_checkpoint: str = _f("", help="MobileSAM checkpoint (mobile_sam.pt) for mask_source mobilesam")


@dataclass
class TrackingConfig:
    backend: str = _f("lk", choices=("lk", "cotracker3"), help="point tracker")
    window: int = _f(16, min=2, help="frames per online chunk window")
    step: int = _f(8, min=1, help="frames between chunk updates")
    backward: bool = _f(True, help="track late queries backwards to the segment start")
    lk_normalize_sigma: float = _f(10.0, min=0.0, help="px: LK aligns frames contrast-normalised at this "
                                   "scale (0: raw frames)")
    lk_win_size: int = _f(21, min=3, help="px: LK's square window at every pyramid level")
    lk_max_level: int = _f(3, min=0, help="LK pyramid levels above the full image")
    lk_iters: int = _f(30, min=1, help="LK iterations per pyramid level (or until a step of 0.01 px)")
    lk_recover_every: int = _f(1, min=1, help="a lost point is looked for on each of this many frames after "
                               "its last sighting, then on every this-many-th (1: every frame)")
    lk_anchor_radius: int = _f(0, min=0, help="px: re-align each track with its query patch ((2r+1)², "
                               "affine) against drift (0: off, chained LK alone)")
    lk_anchor_every: int = _f(2, min=1, help="frames between a track's re-alignments (staggered over tracks)")
    lk_anchor_sample: int = _f(1, min=1, help="px between the query patch's pixels the re-alignment samples, "
                               "in each direction (1: every pixel)")
    lk_blur_exposure: float = _f(0.0, min=0.0, max=1.0, help="fraction of the frame interval the shutter is "
                                 "open: re-alignments compare at equal motion blur and look again for "
                                 "points a step lost (needs lk_anchor_radius > 0; 0: off)")
    lk_blur_estimate: bool = _f(False, help="estimate the exposure online from the re-alignments (the blur is "
                                "compared once it is known; lk_blur_exposure, if > 0, is used until then)")
    checkpoint: str = _f("", help="CoTracker3 online checkpoint (.pth); empty: backend unavailable")


@dataclass
class FilterConfig:
    sigma_reliable: float = _f(0.5, min=0.0, max=1.0, help="max fraction of frames a track may be occluded")
    reliable_over: str = _f("lifetime", choices=("lifetime", "segment"),
                            help="frames σ_reliable counts: the track's lifetime, or the segment (paper)")
    min_visible: int = _f(8, min=1, help="frames a track must be visible in 3-D to be reliable")
    static_method: str = _f("metric", choices=("variance2d", "metric"), help="static-track test")
    static_percentile: float = _f(80.0, min=0.0, max=100.0, help="percentile of the 2-D variance")
    static_min_motion: float = _f(0.02, min=0.0, help="m: metric test, min world displacement")
    lambda_vel: float = _f(0.0, min=0.0, help="smoothing: velocity weight (the paper's 0.5 holds back fast motion)")
    lambda_jerk: float = _f(5.0, min=0.0, help="smoothing: jerk weight")
    dbscan_eps: float = _f(0.1, min=0.0, help="m: DBSCAN neighbourhood radius")
    dbscan_min_samples: int = _f(5, min=1, help="DBSCAN core-point size")


@dataclass
class DepthConfig:
    min: float = _f(0.25, min=0.0, help="m: nearer depth is invalid")
    max: float = _f(3.0, min=0.0, help="m: farther depth is invalid")


@dataclass
class GraphConfig:
    point_sigma: float = _f(0.1, min=0.0, help="m: point factor noise")
    twist_sigma: float = _f(0.1, min=0.0, help="twist prior noise")
    theta_prior_sigma_deg: float = _f(25.0, min=0.0, help="deg: prior on each theta_m")
    huber_k: float = _f(1.345, min=0.0, help="Huber threshold of the robust point factors")
    min_revolute_swing_deg: float = _f(8.0, min=0.0, help="deg: a revolute fit swinging less is "
                                       "typed prismatic (0: BIC alone)")
    swing_prior_radius: float = _f(1.0, min=0.0, help="m: the swing prior spares a revolute fit whose axis lies "
                                   "within this distance of the tracked points (a hinge on the part; 0: none), "
                                   "where the hand's grasp does not tell (hand_cue)")
    max_revolute_radius: float = _f(1.5, min=0.0, help="m: a revolute fit whose axis lies further than this from "
                                    "the tracked points is typed prismatic (a furniture part is narrower; 0: no limit)")
    min_tracks: int = _f(4, min=3, help="tracks a frame needs for its pose summary (3 fix a rigid pose, "
                         "4 leave a residual)")
    min_frames: int = _f(5, min=3, help="frames with a pose summary before a first estimate, and for a final one")
    min_motion: float = _f(0.005, min=0.0, help="m: RMS motion of the part's points before a joint is estimated "
                           "(or more, if the noise says so)")
    hand_cue: bool = _f(True, help="a segment whose tracks give no joint gets the joint the hand's 3-D "
                        "trajectory traces while it grasps (false: the paper's method, tracks only)")


@dataclass
class FusionConfig:
    max_angle_deg: float = _f(15.0, min=0.0, max=180.0, help="deg: a result joins an object of its type whose "
                              "axis is this close in direction ...")
    max_dist: float = _f(0.10, min=0.0, help="m: ... and whose axis line passes this close to its own (revolute)")
    max_dist_prismatic: float = _f(0.30, min=0.0, help="m: the same for prismatic joints, whose line only the "
                                   "part's points place")


@dataclass
class ModelsConfig:
    device: str = _f("auto", pattern=r"auto|cpu|cuda(:\d+)?", means="one of auto, cpu, cuda, cuda:N",
                     help="where the learned models run: auto (CUDA when there is one) | cpu | cuda | cuda:N")


@dataclass
class EstimatorConfig:
    hands: HandsConfig = field(default_factory=HandsConfig)
    segments: SegmentsConfig = field(default_factory=SegmentsConfig)
    queries: QueriesConfig = field(default_factory=QueriesConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    models: ModelsConfig = field(default_factory=ModelsConfig)
