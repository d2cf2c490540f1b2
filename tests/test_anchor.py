"""Drift correction against the query patch (`estimator.tracking.anchor`): the affine alignment itself,
its refusals, and what it does for LK over a long, noisy zoom."""

import dataclasses

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.config import TrackingConfig
from estimator.tracking import LKTracker, make_tracker
from estimator.tracking.anchor import AffineAnchors, _singular_values2, line_kernel

W, H = 320, 240


def texture(seed=0, size=(480, 640)):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random(size).astype(np.float32), (0, 0), 2.0)
    img = cv2.normalize(img, None, 0, 1, cv2.NORM_MINMAX)
    return (30 + 190 * img).astype(np.uint8)


def similarity(scale, deg, centre, shift):
    """2×3 map of a rotation by `deg` and a zoom by `scale` about `centre`, then `shift`."""
    a = np.deg2rad(deg)
    M = scale * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    c = np.asarray(centre, float)
    return np.c_[M, c - M @ c + np.asarray(shift, float)]


@pytest.mark.parametrize("radius, sample_step", [(10, 1), (12, 2)])
def test_alignment_recovers_an_affine_warp_under_a_gain_and_offset(radius, sample_step):
    rng = np.random.default_rng(0)
    img = texture()
    pts = np.stack([rng.uniform(60, 580, 200), rng.uniform(60, 420, 200)], 1).astype(np.float32)
    M = similarity(1.12, 6.0, (320, 240), (3.3, -2.1))
    M[:, :2] = M[:, :2] @ np.array([[1.0, 0.04], [0.0, 0.97]])  # a little shear: a plane turning away
    moved = np.clip(cv2.warpAffine(img.astype(np.float32), M, (640, 480)) * 0.7 + 25, 0, 255).astype(np.uint8)
    true = pts @ M[:, :2].T + M[:, 2]
    start = (true + rng.normal(0, 1.0, true.shape)).astype(np.float32)
    an = AffineAnchors(radius=radius, iters=20, sample_step=sample_step)
    an.add(np.arange(200), img, pts)
    uv, ok = an.refine(np.arange(200), moved, start)
    assert ok.mean() > 0.95
    err = np.linalg.norm(uv[ok] - true[ok], axis=1)
    assert np.median(err) < 0.05 and np.percentile(err, 95) < 0.2
    # The warp is kept for the next frame: the patch's linear map, near M's.
    assert np.median(np.abs(an._A[np.flatnonzero(ok)] - M[:, :2]).max(axis=(1, 2))) < 0.02


def test_a_sparse_template_samples_a_centred_grid():
    """Every 2nd pixel of a radius-12 patch: 13 × 13 samples, the centre among them, symmetric."""
    full, sparse = AffineAnchors(radius=12), AffineAnchors(radius=12, sample_step=2)
    assert len(full._w) == 25 * 25 and len(sparse._w) == 13 * 13
    xy = sparse._xy1[:, :2]
    assert np.any(np.all(xy == 0, axis=1))
    assert {tuple(p) for p in xy} == {tuple(-p) for p in xy} and np.all(np.abs(xy) % 2 == 0)


def test_alignment_refuses_a_patch_that_is_not_there():
    """Another texture at the same place: the alignment must not pull the point anywhere."""
    rng = np.random.default_rng(1)
    pts = np.stack([rng.uniform(60, 580, 100), rng.uniform(60, 420, 100)], 1).astype(np.float32)
    an = AffineAnchors(radius=10)
    an.add(np.arange(100), texture(0), pts)
    uv, ok = an.refine(np.arange(100), texture(5), pts)
    assert ok.mean() < 0.1
    assert np.array_equal(uv[~ok], pts[~ok])


def test_flat_templates_are_never_aligned():
    flat = np.full((480, 640), 128, np.uint8)
    pts = np.array([[100.0, 100.0], [300.0, 200.0]], np.float32)
    an = AffineAnchors()
    an.add(np.arange(2), flat, pts)
    uv, ok = an.refine(np.arange(2), texture(), pts + 1)
    assert not ok.any() and np.array_equal(uv, pts + 1)


def test_a_backward_pass_keeps_its_own_warps():
    rng = np.random.default_rng(2)
    img = texture()
    pts = np.stack([rng.uniform(80, 560, 50), rng.uniform(80, 400, 50)], 1).astype(np.float32)
    M = similarity(1.1, 0.0, (320, 240), (0, 0))
    moved = cv2.warpAffine(img, M, (640, 480))
    an = AffineAnchors(radius=10, iters=20)
    an.add(np.arange(50), img, pts)
    warps = np.broadcast_to(np.eye(2, dtype=np.float32), (50, 2, 2)).copy()
    _, ok = an.refine(np.arange(50), moved, (pts @ M[:, :2].T + M[:, 2]).astype(np.float32), warps)
    assert ok.mean() > 0.9
    assert np.allclose(an._A[:50], np.eye(2))  # the forward warps untouched
    assert np.allclose(warps[ok], 1.1 * np.eye(2), atol=0.02)


@settings(max_examples=50, deadline=None)
@given(st.floats(0.3, 3.0), st.floats(-np.pi, np.pi), st.floats(-0.5, 0.5))
def test_closed_form_singular_values(s, a, shear):
    M = s * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ np.array([[1, shear], [0, 1]])
    M = M[None].astype(np.float32)
    s_max, s_min = _singular_values2(M)
    sv = np.linalg.svd(M[0], compute_uv=False)
    assert s_max[0] == pytest.approx(sv[0], rel=1e-4) and s_min[0] == pytest.approx(sv[1], rel=1e-3, abs=1e-5)


def zoom_sequence(n=60):
    """A textured plane coming 60 % closer over 60 frames while turning, with sensor noise and a motion
    blur that changes from frame to frame: (frames, the 2×3 maps from frame-0 pixels to each frame's)."""
    tex = texture(3, (720, 960))
    rng = np.random.default_rng(4)
    maps = [similarity(1.0 + 0.01 * t, 0.3 * t, (W / 2, H / 2), (0.8 * t, 0.4 * t)) for t in range(n)]
    off = np.array([[1, 0, 320], [0, 1, 240], [0, 0, 1.0]])
    imgs = []
    for M in maps:
        view = np.linalg.inv(np.r_[M, [[0, 0, 1]]])  # view pixel -> plane
        g = cv2.warpPerspective(tex, off @ view, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        k = int(rng.integers(1, 4)) * 2 + 1  # 3–7 px of blur along a random direction
        ker = np.zeros((k, k), np.float32)
        d = (k // 2) * np.array([np.cos(a := rng.uniform(0, np.pi)), np.sin(a)])
        cv2.line(ker, tuple(np.rint(k // 2 - d).astype(int)), tuple(np.rint(k // 2 + d).astype(int)), 1.0)
        g = cv2.filter2D(g.astype(np.float32), -1, ker / ker.sum())  # centred: blur moves nothing
        imgs.append(np.clip(g + rng.normal(0, 3.0, g.shape), 0, 255).astype(np.uint8))
    return imgs, maps


QUERIES = np.stack(np.meshgrid(np.linspace(120, 200, 9), np.linspace(90, 150, 7)), -1).reshape(-1, 2)


def errors(trk, imgs, maps, query_frame=0):
    """Track QUERIES (frame-0 pixels, moved to `query_frame`) through imgs: the errors of the visible
    samples (all frames but the query frame) and the visible share."""
    M = maps[query_frame]
    q = QUERIES @ M[:, :2].T + M[:, 2]
    A0 = np.linalg.inv(np.r_[M, [[0, 0, 1]]])[:2]  # query-frame pixel -> frame-0 pixel
    trk.start()
    for t, g in enumerate(imgs):
        trk.feed(t, g)
        if t == query_frame:
            trk.add_queries(t, q)
    trk.flush()
    tw = trk.tracks()
    p0 = q @ A0[:, :2].T + A0[:, 2]
    e = [np.linalg.norm(tw.uv[t, tw.visible[t]] - (p0 @ M[:, :2].T + M[:, 2])[tw.visible[t]], axis=1)
         for t, M in enumerate(maps) if t != query_frame]
    return np.concatenate(e), np.delete(tw.visible, query_frame, axis=0).mean()


def test_anchoring_stops_lk_drifting_over_a_noisy_zoom():
    """Chained LK accumulates each step's error; LK corrected against each track's query patch does
    not."""
    imgs, maps = zoom_sequence()
    chained, vis_chained = errors(LKTracker(anchor_radius=0), imgs, maps)
    anchored, vis_anchored = errors(LKTracker(anchor_radius=10, anchor_every=2), imgs, maps)
    assert np.median(chained) > 0.5  # the test must have something to correct
    assert np.median(anchored) < 0.3 and np.median(anchored) < 0.4 * np.median(chained)
    assert np.percentile(anchored, 90) < np.percentile(chained, 90)
    assert vis_anchored >= vis_chained - 0.02


def test_late_queries_are_re_aligned_going_backwards_with_the_config_s_anchor():
    """`tracking.lk_anchor_*` reach the tracker, and queries on the last frame tracked back to the
    first are corrected as they go (with their own warps, from the identity at the query)."""
    imgs, maps = zoom_sequence(40)
    trk = make_tracker(TrackingConfig(lk_anchor_radius=10, lk_anchor_every=1))
    assert isinstance(trk, LKTracker) and trk.anchors.r == 10 and trk.anchor_every == 1
    anchored, vis = errors(trk, imgs, maps, query_frame=39)
    chained, _ = errors(make_tracker(TrackingConfig(lk_anchor_radius=0)), imgs, maps, query_frame=39)
    assert vis > 0.9
    assert np.median(anchored) < 0.3 and np.median(anchored) < 0.5 * np.median(chained)


@settings(max_examples=60, deadline=None)
@given(st.floats(1.01, 20.0), st.floats(-np.pi, np.pi))
def test_line_kernel_is_a_centred_box_along_the_motion(length, angle):
    d = np.array([np.cos(angle), np.sin(angle)])
    k = line_kernel(length * d, max_len=40.0)
    h = k.shape[0] // 2
    yy, xx = np.mgrid[-h : h + 1, -h : h + 1]
    assert k.min() >= 0 and abs(k.sum() - 1) < 1e-5
    assert abs((k * xx).sum()) < 1e-4 and abs((k * yy).sum()) < 1e-4  # centred: it moves nothing
    along, across = xx * d[0] + yy * d[1], -xx * d[1] + yy * d[0]
    # A box of length n has variance n²/12; the bilinear splats add less than half a pixel².
    assert 0 <= (k * along**2).sum() - length**2 / 12 < 0.5
    assert (k * across**2).sum() < 0.25


def test_line_kernel_below_a_pixel_and_clipped():
    assert line_kernel(np.array([0.6, 0.5]), 20.0) is None
    k = line_kernel(np.array([30.0, 0.0]), max_len=10.0)
    xx = np.mgrid[-(k.shape[0] // 2) : k.shape[0] // 2 + 1][None, :]
    assert abs((k * xx**2).sum() - 100 / 12) < 0.5


def test_alignment_at_equal_blur_across_different_motion_blurs():
    """The template seen blurred 7 px one way, the frame 11 px another (a camera that turned
    differently fast): aligned as they are, the two pull the point off by most of a pixel; compared at
    equal blur, each blurred by the other's kernel, the alignment is as good as between sharp images."""
    rng = np.random.default_rng(0)
    img = texture(3).astype(np.float32)
    pts = np.stack([rng.uniform(60, 580, 200), rng.uniform(60, 420, 200)], 1).astype(np.float32)
    M = similarity(1.05, 3.0, (320, 240), (2.3, -1.6))
    blur_q, blur_t = np.array([7.0, 2.0]), np.array([-3.0, 11.0])

    def blurred(im, b):
        return cv2.filter2D(im, -1, line_kernel(b, 40.0), borderType=cv2.BORDER_REFLECT).astype(np.uint8)

    query, frame = blurred(img, blur_q), blurred(cv2.warpAffine(img, M, (640, 480)), blur_t)
    true = pts @ M[:, :2].T + M[:, 2]
    start = (true + rng.normal(0, 1.0, true.shape)).astype(np.float32)
    errs = {}
    for max_blur in (0.0, 20.0):
        an = AffineAnchors(radius=10, iters=20, max_blur=max_blur)
        an.add(np.arange(200), query, pts, blur_q)  # as image motions with the shutter always open
        uv, ok = an.refine(np.arange(200), frame, start, None, blur_t, exposure=1.0)
        errs[max_blur] = (ok.mean(), np.median(np.linalg.norm(uv[ok] - true[ok], axis=1)))
    assert errs[0.0][1] > 0.5  # the blurs disagree: off by most of a pixel, where accepted at all
    assert errs[20.0][0] > 0.95 and errs[20.0][1] < 0.12


def test_a_camera_jerk_loses_no_point_when_compared_at_equal_blur():
    """A camera panning at 12 px a frame, blurred over 0.6 of each frame's motion, jerks 26 px for one
    frame. Chained LK loses a fifth of the points there (the blur changed under them); re-aligned with
    their query patches at equal blur, the points the step lost are found where the camera's motion puts
    them, and every point stays tracked, to a few hundredths of a pixel."""
    big = texture(7, (700, 1400)).astype(np.float32)
    steps = [12.0] * 5 + [26.0] + [12.0] * 6
    x = np.concatenate([[0.0], np.cumsum(steps)])
    exposure = 0.6

    def frame(i):
        im = cv2.warpAffine(big, np.float32([[1, 0, -x[i]], [0, 1, 0]]), (640, 480), flags=cv2.INTER_LINEAR)
        if i:
            im = cv2.filter2D(im, -1, line_kernel(np.array([-exposure * steps[i - 1], 0.0]), 40.0),
                              borderType=cv2.BORDER_REFLECT)
        return np.clip(im + np.random.default_rng(i).normal(0, 2, im.shape), 0, 255).astype(np.uint8)

    rng = np.random.default_rng(0)
    q = np.stack([rng.uniform(180, 420, 150), rng.uniform(60, 420, 150)], 1).astype(np.float32)
    true = q[None] - np.stack([np.repeat(x[:, None], len(q), 1), np.zeros((len(x), len(q)))], 2)
    result = {}
    for cfg in (TrackingConfig(), TrackingConfig(lk_anchor_radius=10, lk_blur_exposure=exposure)):
        trk = make_tracker(dataclasses.replace(cfg, step=4))
        trk.motion_prior = lambda a, b, uv: uv - np.array([x[b] - x[a], 0.0])  # the camera's motion
        for i in range(len(x)):
            trk.feed(i, frame(i))
            if i == 0:
                trk.add_queries(0, q)
        trk.flush()
        tw = trk.tracks()
        err = np.linalg.norm(tw.uv - true, axis=2)
        result[cfg.lk_blur_exposure] = (tw.visible[6].mean(), tw.visible[-1].mean(), np.median(err[tw.visible]))
    chained, at_equal_blur = result[0.0], result[exposure]
    assert chained[0] < 0.9 and chained[2] > 0.1
    assert at_equal_blur[0] == 1.0 and at_equal_blur[1] > 0.95 and at_equal_blur[2] < 0.08
