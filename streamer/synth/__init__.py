"""Synthetic RGB-D articulation sequences with ground truth (`artistream synth`), the project's test
bench: a procedural room with articulated furniture, a hand that operates it, a handheld camera and a
Kinect-like sensor model, written in the Arti4D raw layout so one reader serves both.

    from streamer.synth import generate
    seq_dir = generate("out/kitchen_0", scene="kitchen", preset="easy", seed=0, frames=600)

Besides the Arti4D layout a sequence carries `labels/NAME_<ts>.png` (0 static,
k = 1..K the k-th object of NAME.json, 255 hand and arm) and `joint_states.csv` (`frame,object,theta`);
`streamer.synth.truth` loads them and predicts the exact motion of any pixel.

Presets: `easy` — textured parts, the hand leaves the view between interactions, each object operated
once, moderate camera motion; `hard` — dark / metal / glass parts without depth and textureless ones,
the hand sometimes left in view between interactions, repeated interactions with one object, faster
motions, closer views (more hand occlusion), stronger tremor, motion blur and exposure changes.
"""

from __future__ import annotations

import logging
from pathlib import Path

from .scene import STYLES

log = logging.getLogger(__name__)

PRESETS = ("easy", "hard")

# EASY/HARD rule per interaction (an object is HARD when any of its interactions is), in the spirit
# of the paper's Arti4D annotation: hand visibility, depth coverage, occlusion, retraction.
HARD_RULE = {
    "min_depth_coverage": 0.6,  # valid-depth fraction of the part's visible pixels while it moves
    "max_hand_occlusion": 0.3,  # median fraction of the part hidden behind the hand while it moves
    "min_hand_visible": 0.7,  # fraction of the interaction's frames in which the hand is visible
    "min_part_visible": 0.7,  # fraction of its frames in which the part is (not hidden behind another)
    "retracted": True,  # the hand leaves the view before the next interaction and after the previous
}


def generate(
    out_dir,
    scene: str = "kitchen",
    preset: str = "easy",
    seed: int = 0,
    frames: int = 600,
    size: tuple[int, int] = (640, 480),
    fps: float = 15,
    progress: bool = True,
) -> Path:
    """Render a sequence into `out_dir` (its name is the sequence name) and return the directory."""
    from .pipeline import run

    if scene not in STYLES:
        raise ValueError(f"unknown scene {scene!r}; choose one of {', '.join(STYLES)}")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if frames < 2:
        raise ValueError("frames must be at least 2")
    W, H = (int(v) for v in size)
    if W < 32 or H < 24:
        raise ValueError(f"size {W}x{H} is too small (at least 32x24)")
    return run(Path(out_dir), scene, preset, int(seed), int(frames), (W, H), float(fps), progress)


__all__ = ["generate", "STYLES", "PRESETS", "HARD_RULE"]
