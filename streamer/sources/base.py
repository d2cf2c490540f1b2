"""What every source provides: lazy, indexable frames plus whatever ground truth the sequence has."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from estimator.frame import Frame


@dataclass
class GtAxis:
    """A ground-truth articulation axis in the world frame (`<SEQUENCE>.json`)."""

    name: str
    position: np.ndarray  # (3,)
    axis: np.ndarray  # (3,) unit
    type: str | None = None  # "revolute" | "prismatic" (metadata.yaml or the synthetic json)
    difficulty: str | None = None  # "EASY" | "HARD"


@dataclass
class GtSegment:
    """A ground-truth interaction interval, frame indices inclusive (`matched_cues.csv`)."""

    start: int
    end: int
    object: str | None = None  # the `<SEQUENCE>.json` entry, when known (synthetic: OBJECT column)


@dataclass
class GroundTruth:
    T_wc: np.ndarray | None = None  # (N, 4, 4) per frame, NaN rows where unknown
    axes: dict[str, GtAxis] = field(default_factory=dict)
    segments: list[GtSegment] = field(default_factory=list)
    has_hand_masks: bool = False


class Source(Protocol):
    """A recorded sequence. Frames decode on demand (`source[i]`), so memory is flat in its length;
    a frame that cannot be decoded raises `streamer.errors.FrameError`."""

    name: str
    timestamps: np.ndarray  # (N,) seconds
    gt: GroundTruth

    def __len__(self) -> int: ...

    def __getitem__(self, i: int) -> Frame: ...
