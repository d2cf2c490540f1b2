"""Hand detectors: oracle, the classical skin detector (colour, morphology, depth gate), the factory."""

import numpy as np
import pytest
from frontend_scene import SKIN_RGB, Scene

from estimator.frame import Frame
from estimator.hands import OracleHands, SkinHands, hand_signal, make_hand_detector

K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])


def iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def test_skin_finds_the_rendered_hand_and_nothing_else():
    sc = Scene()
    det = SkinHands()
    for t in (10, 30, 50, 90):
        f = sc.frame(t)
        m = det(f)
        assert m.shape == f.hand_mask.shape and m.dtype == bool
        if f.hand_mask.any():
            assert iou(m, f.hand_mask) > 0.85
        else:
            assert m.sum() == 0


def test_depth_gate_rejects_far_skin_coloured_surfaces():
    rng = np.random.default_rng(0)
    rgb = np.full((240, 320, 3), 90, np.uint8)
    rgb[40:200, 20:140] = np.clip(SKIN_RGB + rng.normal(0, 3, (160, 120, 3)), 0, 255)  # far: a wall
    rgb[80:160, 200:280] = np.clip(SKIN_RGB + rng.normal(0, 3, (80, 80, 3)), 0, 255)  # near: a hand
    depth = np.full((240, 320), 2.5, np.float32)
    depth[80:160, 200:280] = 0.6
    m = SkinHands()(Frame(0, 0.0, rgb, depth, K))
    assert m[100:140, 220:260].all()
    assert not m[40:200, 20:140].any()
    # Orange-brown wood (hue ~35°) has a skin-like chrominance but is not skin.
    wood = np.zeros_like(rgb)
    wood[:] = (150, 95, 45)
    assert not SkinHands()(Frame(0, 0.0, wood, np.full((240, 320), 0.6, np.float32), K)).any()


def test_oracle_and_signal():
    sc = Scene()
    f = sc.frame(30)
    assert np.array_equal(OracleHands()(f), f.hand_mask)
    f0 = sc.frame(30, with_mask=False)
    assert not OracleHands()(f0).any()
    assert hand_signal(f.hand_mask, 0.002) and not hand_signal(np.zeros((10, 10), bool), 0.002)
    assert not hand_signal(np.zeros((0, 0), bool), 0.0)


def test_factory():
    assert isinstance(make_hand_detector("auto", True), OracleHands)
    assert isinstance(make_hand_detector("auto", False), SkinHands)
    assert isinstance(make_hand_detector("skin", True), SkinHands)
    with pytest.raises(ValueError, match="no ground-truth hand masks"):
        make_hand_detector("oracle", False)
    with pytest.raises(ValueError, match="auto | oracle | skin"):
        make_hand_detector("learned", True)


def test_signal_needs_the_hand_to_reach_into_the_view():
    m = np.zeros((240, 320), bool)
    m[200:240, 200:320] = True  # a forearm resting along the lower edge: 6 % of the image
    assert hand_signal(m, 0.002, 0.0) and not hand_signal(m, 0.002, 0.2)
    m[120:200, 150:200] = True  # ... now reaching up into the scene
    assert hand_signal(m, 0.002, 0.2)
