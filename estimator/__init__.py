"""ArtiStream's estimator: ArtiPoint's stages as online computation (no files, no Rerun).

hands → segments → queries → tracking → lifting → filtering → factor graph → joint
"""

from estimator.config import EstimatorConfig
from estimator.frame import Frame
from estimator.joint import fit_poses
from estimator.types import (
    ArticulationResult,
    BackEndOutput,
    FrontEndOutput,
    JointEstimate,
    StepOutput,
    WorldTracks,
)

__all__ = ["ArticulationResult", "BackEndOutput", "EstimatorConfig", "Frame", "FrontEndOutput", "JointEstimate",
           "fit_poses", "StepOutput", "WorldTracks"]
