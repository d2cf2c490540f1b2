"""Hand detection (paper §3.1): a binary hand mask H_t per frame, behind the `HandDetector` protocol.

Backends, one module each:

- `oracle.OracleHands`: the sequence's ground-truth masks (`Frame.hand_mask`; synthetic data has them);
- `skin.SkinHands`: the classical detector, colour proposing and depth and motion deciding;
- `deeplab.DeepLabHands`: the paper's learned segmenter (DeepLabV3-ResNet50), with weights the user
  supplies (`hands.checkpoint`); it imports torch, so it is imported only when chosen.

`base` holds the protocol and the hand signal d_t the front-end segments on. A new backend implements
`HandDetector` in a module of its own and gets a name in `make_hand_detector`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from estimator.hands.base import HandDetector, border_distance, hand_contact, hand_signal, hand_tip
from estimator.hands.oracle import OracleHands
from estimator.hands.skin import SkinHands, SkinParams

if TYPE_CHECKING:
    from estimator.config import EstimatorConfig

__all__ = ["HandDetector", "HandModelUnavailable", "OracleHands", "SkinHands", "SkinParams", "border_distance",
           "hand_contact", "hand_signal", "hand_tip", "make_hand_detector"]


class HandModelUnavailable(RuntimeError):
    """The learned hand detector cannot run (no checkpoint, a file that is not its weights, no such
    device); the message says why. Defined here, so that catching it does not import torch."""


def make_hand_detector(name: str, has_masks: bool, params: SkinParams | None = None,
                       cfg: EstimatorConfig | None = None) -> HandDetector:
    """`hands.detector`: auto (oracle when the source has ground-truth masks, else deeplab when
    hands.checkpoint is set, else skin) | oracle | skin | deeplab. `cfg` gives deeplab its checkpoint,
    `cpu_stride` and `models.device` (default: the shipped config, which has no checkpoint)."""
    if cfg is None:
        from estimator.config import EstimatorConfig

        cfg = EstimatorConfig()
    if name == "auto":
        name = "oracle" if has_masks else "deeplab" if cfg.hands.checkpoint else "skin"
    if name == "oracle":
        if not has_masks:
            raise ValueError("hands.detector=oracle: this sequence has no ground-truth hand masks "
                             "(choose skin, deeplab or auto)")
        return OracleHands()
    if name == "skin":
        return SkinHands(params)
    if name == "deeplab":
        from estimator.hands.deeplab import DeepLabHands

        return DeepLabHands(cfg.hands.checkpoint, cfg.models.device, cfg.hands.cpu_stride)
    raise ValueError(f"hands.detector: unknown {name!r} (auto | oracle | skin | deeplab)")
