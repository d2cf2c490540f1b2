"""Query selection: prompt grid, hand tip, depth masks near the hand, GFTT corners, caps and dedup."""

import dataclasses

import cv2
import numpy as np
import pytest
from frontend_scene import Scene

from estimator.config import QueriesConfig
from estimator.queries import (
    DepthMasks,
    QuerySelector,
    _thin,
    depth_edges,
    gftt_in_mask,
    hand_tip,
    make_mask_source,
    prompt_grid,
)


def test_prompt_grid_around_not_on_the_hand():
    m = np.zeros((240, 320), bool)
    m[100:140, 150:190] = True
    p = prompt_grid(m, 25, margin=0.5, min_margin=20)
    assert 0 < len(p) <= 25
    assert not m[np.rint(p[:, 1]).astype(int), np.rint(p[:, 0]).astype(int)].any()
    assert p[:, 0].min() >= 150 - 20 - 1 and p[:, 0].max() <= 189 + 20 + 1
    assert len(prompt_grid(np.zeros((10, 10), bool))) == 0


def test_hand_tip_is_the_far_end_of_the_arm():
    # An arm from the image corner (near) to the hand (far): the tip is the far part.
    m = np.zeros((240, 320), bool)
    d = np.zeros((240, 320), np.float32)
    for i in range(200):
        u, v = 310 - i, 230 - i // 2
        m[v - 6 : v + 6, u - 6 : u + 6] = True
        d[v - 6 : v + 6, u - 6 : u + 6] = 0.3 + 0.004 * i  # 0.3 m at the corner, 1.1 m at the hand
    tip, z = hand_tip(m, d)
    assert z is not None and 0.95 < z < 1.12
    us = np.nonzero(tip)[1]
    assert us.max() < 160 and tip.sum() < 0.3 * m.sum()
    tip2, z2 = hand_tip(m, np.zeros_like(d))  # no depth: the whole mask, no depth
    assert z2 is None and np.array_equal(tip2, m)


def test_depth_masks_pick_the_object_at_the_hand():
    sc = Scene()
    rgb, depth, labels, _ = sc.render(40)
    f = sc.frame(40)
    prompts = prompt_grid(f.hand_mask, 25)
    masks = DepthMasks(dist_thresh=0.2)(f, f.hand_mask, prompts)
    assert len(masks) >= 1
    allm = np.logical_or.reduce(masks)
    assert (labels[allm] == 1).mean() > 0.95  # the drawer (1.2 m), not the wall (1.5 m) nor the hand
    assert not (allm & f.hand_mask).any()


def test_selector_corners_caps_dedup_and_budget():
    sc = Scene()
    f = sc.frame(40)
    _, _, labels, _ = sc.render(40)
    gray = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
    cfg = QueriesConfig(max_feat_points=30)
    sel = QuerySelector(cfg, dilate_kernel=5)
    q = sel.select(f, gray, f.hand_mask, budget=1500)
    assert 5 <= len(q.points) <= 30 * max(1, len(q.masks))
    iu, iv = np.rint(q.points[:, 0]).astype(int), np.rint(q.points[:, 1]).astype(int)
    assert (labels[iv, iu] == 1).mean() > 0.95
    hand_d = cv2.dilate(f.hand_mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert not hand_d[iv, iu].any()
    # Budget and dedup against points already tracked.
    assert len(sel.select(f, gray, f.hand_mask, budget=3).points) == 3
    assert len(sel.select(f, gray, f.hand_mask, budget=0).points) == 0
    q2 = sel.select(f, gray, f.hand_mask, budget=1500, existing_uv=q.points)
    assert len(q2.points) == 0
    assert len(sel.select(f, gray, np.zeros_like(f.hand_mask), budget=1500).points) == 0


def test_gftt_in_mask_stays_inside():
    rng = np.random.default_rng(0)
    g = cv2.GaussianBlur(rng.integers(0, 255, (120, 160)).astype(np.uint8), (0, 0), 1.5)
    m = np.zeros((120, 160), bool)
    m[30:70, 40:100] = True
    c = gftt_in_mask(g, m, 25)
    assert 0 < len(c) <= 25
    assert m[np.rint(c[:, 1]).astype(int), np.rint(c[:, 0]).astype(int)].all()
    assert len(gftt_in_mask(g, np.zeros_like(m), 25)) == 0


def test_gftt_finds_the_paint_grain_beside_a_printed_label():
    # A front of faint grain (σ ≈ 5 grey levels) with a black-on-white label in one corner: the label's
    # corners are two orders stronger than the grain's, and the mask still gets its cap of corners,
    # most of them on the grain (a relative quality of 0.01 leaves it none).
    rng = np.random.default_rng(1)
    g = 128 + cv2.GaussianBlur(rng.normal(0, 20, (120, 160)), (0, 0), 1.2)
    g[10:30, 10:40] = 255
    g[15:25, 15:35] = 0
    g = np.clip(g, 0, 255).astype(np.uint8)
    m = np.ones((120, 160), bool)
    c = gftt_in_mask(g, m, 40, min_distance=6)
    off_label = (c[:, 0] > 45) | (c[:, 1] > 35)
    assert len(c) == 40 and off_label.sum() >= 30
    strict = gftt_in_mask(g, m, 40, quality=0.01, min_distance=6)
    assert ((strict[:, 0] > 45) | (strict[:, 1] > 35)).sum() < 5


def test_mobilesam_source_names_the_extra(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "mobile_sam", None)  # not installed, whatever an earlier test imported
    with pytest.raises(RuntimeError, match=r"artistream\[mobilesam\]"):
        make_mask_source(QueriesConfig(mask_source="mobilesam"), 0.25, 3.0)


def test_depth_edges_mark_steps_and_holes_not_slopes():
    """A 5 cm step and a hole are edges within `radius` of them; a steeply tilted plane is not."""
    H, W = 60, 80
    u = np.arange(W, dtype=np.float32)[None].repeat(H, 0)
    slope = 1.0 + 0.004 * u  # 4 mm per pixel: a plane seen at a grazing angle
    e = depth_edges(slope, radius=5)
    assert not e[6:-6, 6:-6].any()
    step = np.where(u < 40, 1.0, 1.05).astype(np.float32)
    step[30, 10] = 0.0  # a hole
    e = depth_edges(step, radius=5)
    cols = np.flatnonzero(e[10])
    assert cols.min() == 34 and cols.max() == 45  # the step's two pixels (39, 40), and 5 px either side
    assert e[25:36, 5:16].all() and not e[20, 20]


def test_selector_avoids_corners_on_depth_steps():
    """Corners of texture that straddles a depth step (a drawer's edge against its cabinet) are not
    queried: such a patch belongs to neither surface once they move apart."""
    sc = Scene()
    f = sc.frame(40)
    gray = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
    sel = QuerySelector(QueriesConfig(max_feat_points=200), dilate_kernel=5)
    q = sel.select(f, gray, f.hand_mask, budget=1500)
    assert len(q.points)
    edges = depth_edges(f.depth, 5)
    iu, iv = np.rint(q.points[:, 0]).astype(int), np.rint(q.points[:, 1]).astype(int)
    assert not edges[iv, iu].any()


def test_selector_on_the_masks_box_is_the_whole_image_computation():
    """The selector filters only the masks' bounding box (grown by what its filters reach): the corners
    are those the same steps give on the whole image, for a mask inside the image and one cut by its
    border."""
    sc = Scene()
    for k, shift in ((40, 0), (40, 150)):
        f = sc.frame(k)
        if shift:  # the scene moved left until the drawer's mask is cut by the image's left border
            f = dataclasses.replace(f, rgb=np.roll(f.rgb, -shift, 1), depth=np.roll(f.depth, -shift, 1),
                                    hand_mask=np.roll(f.hand_mask, -shift, 1))
        gray = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
        cfg = QueriesConfig(max_feat_points=200)
        sel = QuerySelector(cfg, dilate_kernel=5)
        q = sel.select(f, gray, f.hand_mask, budget=1500)
        assert len(q.masks) and len(q.points)
        hand_d = cv2.dilate(f.hand_mask.astype(np.uint8), sel._dilate).astype(bool)
        smooth = ~depth_edges(f.depth, 5)
        ref = [gftt_in_mask(gray, cv2.erode(m.astype(np.uint8), sel._erode).astype(bool) & smooth & ~hand_d,
                            200, min_distance=sel.min_distance) for m in q.masks]
        assert np.array_equal(q.points, _thin(np.concatenate(ref), sel.min_distance))
        if shift:
            assert any(m[:, 0].any() for m in q.masks)
