"""Hand detection (paper §3.1): a binary hand mask H_t per frame, behind the `HandDetector` protocol.

Backends, one module each:

- `oracle.OracleHands`: the sequence's ground-truth masks (`Frame.hand_mask`; synthetic data has them);
- `skin.SkinHands`: the classical detector, colour proposing and depth and motion deciding.

`base` holds the protocol and the hand signal d_t the front-end segments on. A new backend (a learned
segmenter) implements `HandDetector` in a module of its own and gets a name in `make_hand_detector`.
"""

from __future__ import annotations

from estimator.hands.base import HandDetector, border_distance, hand_signal
from estimator.hands.oracle import OracleHands
from estimator.hands.skin import SkinHands, SkinParams

__all__ = ["HandDetector", "OracleHands", "SkinHands", "SkinParams", "border_distance", "hand_signal",
           "make_hand_detector"]


def make_hand_detector(name: str, has_masks: bool, params: SkinParams | None = None) -> HandDetector:
    """`hands.detector`: auto (oracle when the source has ground-truth masks, else skin) | oracle | skin."""
    if name == "auto":
        name = "oracle" if has_masks else "skin"
    if name == "oracle":
        if not has_masks:
            raise ValueError("hands.detector=oracle: this sequence has no ground-truth hand masks "
                             "(choose skin or auto)")
        return OracleHands()
    if name == "skin":
        return SkinHands(params)
    raise ValueError(f"hands.detector: unknown {name!r} (auto | oracle | skin)")
