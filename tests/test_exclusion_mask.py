"""`ArtiStream.exclusion_mask`: the pixels odometry must ignore in the next frame, the hand and the hull of
the open segment's tracked points, dilated."""

from __future__ import annotations

import numpy as np

from estimator.config import EstimatorConfig
from estimator.pipeline import ArtiStream
from estimator.types import FrontEndOutput


def stream_after(out: FrontEndOutput | None) -> ArtiStream:
    s = ArtiStream(EstimatorConfig(), frontend=None)  # exclusion_mask reads only the last front-end output
    s._last = out
    return s


def test_no_frame_yet_or_no_hand_mask_means_no_mask():
    assert stream_after(None).exclusion_mask() is None
    assert stream_after(FrontEndOutput(frame=0, timestamp=0.0)).exclusion_mask() is None


def test_hand_only_is_dilated():
    hand = np.zeros((120, 160), bool)
    hand[50:60, 70:80] = True
    m = stream_after(FrontEndOutput(frame=0, timestamp=0.0, hand_mask=hand)).exclusion_mask()
    assert m[hand].all() and m[55, 92] and not m[55, 100] and not m[10, 10]


def test_the_tracked_part_is_masked_before_the_filter_calls_it_dynamic():
    # Early in a segment no track is dynamic yet, but the part already moves and drags odometry:
    # the hull of all the segment's tracked points is masked.
    hand = np.zeros((120, 160), bool)
    hand[5:10, 5:10] = True
    uv = np.array([[100, 60], [140, 60], [140, 100], [100, 100], [np.nan, np.nan]], np.float32)
    out = FrontEndOutput(frame=3, timestamp=0.1, hand_mask=hand, tracks_uv=uv,
                         tracks_visible=np.ones(5, bool), tracks_dynamic=np.zeros(5, bool))
    m = stream_after(out).exclusion_mask()
    assert m[80, 120] and m[60:101, 100:141].all()  # inside the hull
    assert not m[20, 60] and not m[110, 30]  # far from hand and hull
