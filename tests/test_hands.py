"""Hand detectors: oracle, the classical skin detector (colour, morphology, depth gate), the factory."""

import numpy as np
import pytest
from frontend_scene import SKIN_RGB, Scene

from estimator.frame import Frame
from estimator.hands import OracleHands, SkinHands, SkinParams, hand_contact, hand_signal, make_hand_detector

K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])


def iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def test_skin_finds_the_rendered_hand_and_nothing_else():
    sc = Scene()
    det = SkinHands()
    for t in range(91):  # a stream: the scenery test compares with past frames
        f = sc.frame(t)
        m = det(f)
        if t not in (10, 30, 50, 90):
            continue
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


def _pinhole(W=160, H=120, f=150.0):
    return np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])


def test_depth_cut_takes_the_far_side_of_a_step_and_the_dropped_pixels_in_it():
    det = SkinHands(SkinParams(cut_px=2))
    z = np.full((20, 40), 1.0, np.float32)
    z[:, 20:] = 0.5  # a near surface on the right
    z[:, 19] = 0.0  # the sensor dropped the mixed column
    cut = det.depth_cut(z)
    # far side: the valid column that sees the near surface within 2 px ...
    assert cut[:, 18].all() and not cut[:, :18].any()
    assert cut[:, 19].all()  # ... the dropped column between them ...
    assert not cut[:, 20:].any()  # ... never the near side
    # a smooth slope (no step above 2 cm + 3 %) is not cut
    assert not det.depth_cut(np.tile(np.linspace(0.5, 0.8, 40, dtype=np.float32), (20, 1))).any()


def test_outline_occlusion_counts():
    det = SkinHands(SkinParams(near_px=3))
    z = np.full((40, 40), 1.0, np.float32)
    region = np.zeros((40, 40), bool)
    region[10:20, 10:20] = True
    z[region] = 0.5  # a square in front of a wall: all of its outline occludes
    n_ol, n_kn, n_occ = det.outline_occlusion(region, z)
    assert n_ol == 36 and n_kn == 36 and n_occ == 36
    z[region] = 1.0  # flush with the wall: none does
    assert det.outline_occlusion(region, z) == (36, 36, 0)
    z[:, :] = 0.0  # no depth outside: nothing is known
    z[region] = 0.5
    assert det.outline_occlusion(region, z)[1:] == (0, 0)
    # the image border is not outline: a region along the bottom edge has only three sides
    z[:] = 1.0
    region[:] = False
    region[30:40, 10:20] = True
    z[region] = 0.5
    n_ol, n_kn, n_occ = det.outline_occlusion(region, z)
    assert n_ol == n_occ == 10 + 8 + 8  # top row, and the sides without their border pixels


def test_world_static_sees_fixed_scenery_and_a_moving_hand():
    Kw = _pinhole()
    det = SkinHands()
    H, W = 120, 160
    region = np.zeros((H, W), bool)
    region[40:80, 60:100] = True

    def wall_depth(T_wc):  # a fronto-parallel wall at world z = 2, seen from a camera translated by T_wc
        return np.full((H, W), 2.0 - T_wc[2, 3], np.float32)

    for t in range(6):  # the camera slides sideways 1 cm a frame
        T = np.eye(4)
        T[0, 3] = 0.01 * t
        z = wall_depth(T)
        det._past.append((t, z, z, z, T))
    T = np.eye(4)
    T[0, 3] = 0.06
    z = wall_depth(T)
    assert det.world_static(region, z, Kw, T, 6) == 1.0  # a patch of the wall: fixed in the world
    z_hand = z.copy()
    z_hand[region] = 0.6  # something 1.4 m nearer where the past frames saw the wall: it moved
    assert det.world_static(region, z_hand, Kw, T, 6) == 0.0
    assert np.isnan(det.world_static(region, z, Kw, None, 6))  # no pose, no test
    det.reset()
    assert np.isnan(det.world_static(region, z, Kw, T, 6))  # no past yet


def test_split_off_plane_returns_what_stands_in_front():
    Kw = _pinhole()
    det = SkinHands()
    z = np.full((120, 160), 1.0, np.float32)  # a door, 1 m away
    region = np.zeros((120, 160), bool)
    region[20:100, 20:140] = True
    fist = np.zeros_like(region)
    fist[50:70, 70:90] = True
    z[fist] = 0.85  # a fist 15 cm in front of it, touching it in colour
    parts = det.split_off_plane(region, z, Kw, area_img=120 * 160)
    assert len(parts) == 1
    assert iou(parts[0], fist) > 0.8
    # a region that is all one plane leaves nothing in front
    z[fist] = 1.0
    assert det.split_off_plane(region, z, Kw, area_img=120 * 160) == []


def test_colour_model_learns_to_drop_this_scenes_skin_coloured_surface():
    import cv2

    det = SkinHands(SkinParams(adapt_mass=100))
    hand_rgb, wood_rgb = (200, 120, 90), (170, 115, 70)  # both pass the fixed skin test
    img = np.zeros((120, 160, 3), np.uint8)
    img[:, :80] = hand_rgb
    img[:, 80:] = wood_rgb
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    assert (det.skin_pixels(img) > 0).all()
    assert (det.colour_model_mask(hsv) == 255).all()  # nothing learnt yet: every colour passes
    hand = np.zeros((120, 160), np.uint8)
    hand[10:110, 10:70] = 1
    cand = np.ones((120, 160), bool)
    for _ in range(3):  # the left half was a confidently detected hand, the right half never was
        det.update_colour_model(hsv, cand, hand, hand * 255)
    keep = det.colour_model_mask(hsv) > 0
    assert keep[:, :80].all() and not keep[:, 80:].any()
    # a hand the detector missed is not learnt as background: its colour stays
    det.update_colour_model(hsv, cand, np.zeros_like(hand), np.zeros_like(hand))
    assert (det.colour_model_mask(hsv) > 0)[:, :80].all()
    det.reset()
    assert (det.colour_model_mask(hsv) == 255).all()


def _hand_before_a_wall(hand_z, wall_z=1.0, wall_valid=True):
    """A hand and forearm entering from the right border, at depth hand_z before a wall at wall_z."""
    depth = np.full((240, 320), wall_z if wall_valid else 0.0, np.float32)
    mask = np.zeros((240, 320), bool)
    mask[100:140, 150:320] = True  # the forearm, out of the right border
    mask[90:150, 120:180] = True  # the hand
    depth[mask] = hand_z
    return mask, depth


@pytest.mark.parametrize("hand_z,wall_valid,expected", [
    (0.93, True, True),  # on a handle, the front 7 cm behind the hand
    (0.5, True, False),  # held in free space, the scene half a metre behind it
    (0.93, False, None),  # a front without depth (glass, black): cannot be told
])
def test_hand_contact_is_the_depth_right_behind_the_hands_tip(hand_z, wall_valid, expected):
    mask, depth = _hand_before_a_wall(hand_z, wall_valid=wall_valid)
    assert hand_contact(mask, depth, K, 0.25, 3.0) is expected


def test_hand_contact_looks_at_the_tip_not_the_forearm():
    # The forearm lies on a counter (the depth behind it is the arm's), the hand's tip is in free space.
    mask, depth = _hand_before_a_wall(0.5)
    depth[95:145, 200:320] = 0.52
    assert hand_contact(mask, depth, K, 0.25, 3.0) is False
    assert hand_contact(np.zeros_like(mask), depth, K, 0.25, 3.0) is None


def test_hand_contact_on_the_rendered_scene():
    sc = Scene(n=120, hand_on=(20, 100), rest=(60, 80))
    f_grasp, f_rest = sc.frame(40), sc.frame(70)
    assert hand_contact(f_grasp.hand_mask, f_grasp.depth, sc.K, 0.25, 3.0) is True
    assert hand_contact(f_rest.hand_mask, f_rest.depth, sc.K, 0.25, 3.0) is False
    assert hand_signal(f_rest.hand_mask, 0.002, 0.2)  # the resting hand is in view
