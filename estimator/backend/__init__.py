"""The back-end: the articulation of each interaction segment and the objects they belong to.

rigid  — batched robust rigid fits of a segment's tracks and its landmark model (`RigidPart`)
online — `SegmentEstimator`: per-chunk iSAM2 updates and the live, BIC-selected estimate
refine — the batch refinement of a closed segment
fusion — `ObjectFusion`: repeated interactions with one object → one object_id
"""

from estimator.backend.fusion import FusedObject, ObjectFusion
from estimator.backend.online import SegmentEstimator
from estimator.types import PRISMATIC, REVOLUTE

__all__ = ["FusedObject", "ObjectFusion", "SegmentEstimator", "PRISMATIC", "REVOLUTE"]
