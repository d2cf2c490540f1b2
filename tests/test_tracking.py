"""LK tracker in online chunks: a textured plane under known homographies, occlusion, late queries."""

import cv2
import numpy as np
import pytest

from estimator.config import TrackingConfig
from estimator.queries import gftt_in_mask
from estimator.tracking import LKTracker, make_tracker
from estimator.tracking.lk_step import normalize_contrast

W, H = 320, 240


def texture(seed=0, size=(480, 640)):
    rng = np.random.default_rng(seed)
    base = rng.random((size[0] // 8, size[1] // 8)).astype(np.float32)
    img = cv2.resize(base, (size[1], size[0]), interpolation=cv2.INTER_CUBIC)
    img += 0.3 * cv2.GaussianBlur(rng.random(size).astype(np.float32), (0, 0), 1.5)
    img = (img - img.min()) / (img.max() - img.min())
    return (40 + 180 * img).astype(np.uint8)


def homography(t):
    """A smooth motion: translation, rotation about the centre and a little zoom/perspective."""
    a = np.deg2rad(0.4 * t)
    s = 1.0 + 0.003 * t
    c, si = np.cos(a) * s, np.sin(a) * s
    cx, cy = W / 2, H / 2
    Hm = np.array([[c, -si, cx - c * cx + si * cy + 1.1 * t], [si, c, cy - si * cx - c * cy + 0.6 * t],
                   [1e-6 * t, 0, 1]])
    return Hm


def frames(n, tex):
    # The texture is larger than the view and offset so that warped views stay textured.
    off = np.array([[1, 0, 160], [0, 1, 120], [0, 0, 1.0]])
    for t in range(n):
        M = off @ np.linalg.inv(homography(t))  # view pixel -> texture pixel
        yield cv2.warpPerspective(tex, M, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)


def apply_h(Hm, p):
    q = np.c_[p, np.ones(len(p))] @ Hm.T
    return q[:, :2] / q[:, 2:]


def track(imgs, queries, **kw):
    """Feed `imgs` to a fresh LKTracker(window=16, step=8, **kw), query `queries` on frame 0; its tracks."""
    trk = LKTracker(window=16, step=8, **kw)
    trk.start()
    for t, g in enumerate(imgs):
        trk.feed(t, g)
        if t == 0:
            trk.add_queries(0, queries)
    return trk.tracks()


def test_tracks_follow_homography_in_chunks():
    tex = texture()
    imgs = list(frames(40, tex))
    trk = LKTracker(window=16, step=8)
    trk.start()
    chunks = []
    q = None
    for t, g in enumerate(imgs):
        out = trk.feed(t, g)
        if t == 0:
            mask = np.zeros((H, W), bool)
            mask[30:-30, 30:-30] = True
            q = gftt_in_mask(g, mask, 150)
            trk.add_queries(0, q)
        if out is not None:
            chunks.append(out)
    assert [len(c.frames) for c in chunks] == [8, 16, 16, 16, 16]  # first chunk has 8 frames
    assert chunks[-1].frames.tolist() == list(range(24, 40))
    tw = trk.tracks()
    errs = []
    for t in range(40):
        gt = apply_h(homography(t), q)
        inside = (gt[:, 0] > 12) & (gt[:, 0] < W - 12) & (gt[:, 1] > 12) & (gt[:, 1] < H - 12)
        v = tw.visible[t] & inside
        errs.append(np.linalg.norm(tw.uv[t, v] - gt[v], axis=1))
        # Nearly all in-view points stay tracked on a clean texture.
        assert tw.visible[t][inside].mean() > 0.9
    e = np.concatenate(errs)
    # Translation-only LK lags a rotating patch a little each frame (≈0.02 px at 0.4°/frame here).
    assert np.median(e) < 0.5 and np.percentile(e, 95) < 1.5


def test_late_queries_are_tracked_backwards():
    tex = texture(1)
    imgs = list(frames(24, tex))
    trk = LKTracker(window=16, step=8, backward=True)
    trk.start()
    q = None
    for t, g in enumerate(imgs):
        trk.feed(t, g)
        if t == 13:
            mask = np.zeros((H, W), bool)
            mask[50:-50, 50:-50] = True
            q = gftt_in_mask(g, mask, 60)
            ids = trk.add_queries(13, q)
            assert ids.tolist() == list(range(len(q)))
    tw = trk.tracks()
    q0 = apply_h(homography(0) @ np.linalg.inv(homography(13)), q)
    v = tw.visible[0]
    assert v.mean() > 0.9
    assert np.median(np.linalg.norm(tw.uv[0, v] - q0[v], axis=1)) < 0.3
    # Without backward tracking, the earlier frames stay empty.
    trk = LKTracker(window=16, step=8, backward=False)
    trk.start()
    for t, g in enumerate(imgs):
        trk.feed(t, g)
        if t == 13:
            trk.add_queries(13, q)
    assert not trk.tracks().visible[:13].any()


def test_occlusion_and_fb_check():
    tex = texture(2)
    imgs = list(frames(20, tex))
    trk = LKTracker(window=16, step=8)
    trk.start()
    mask = np.zeros((H, W), bool)
    mask[40:-40, 40:-40] = True
    q = gftt_in_mask(imgs[0], mask, 100)
    for t, g in enumerate(imgs):
        if t == 10:
            g = g.copy()
            g[:, : W // 2] = texture(99)[:H, : W // 2]  # the left half changes completely (occluder)
        occ = None
        if t == 12:
            occ = np.zeros((H, W), bool)
            occ[:, -80:] = True  # a known occluder (the hand mask) over the right side
        trk.feed(t, g, occluder=occ)
        if t == 0:
            trk.add_queries(0, q)
    tw = trk.tracks()
    left = q[:, 0] < W / 2 - 25
    assert tw.visible[9, left].mean() > 0.9
    assert tw.visible[10, left].mean() < 0.1  # appearance change breaks the forward–backward check
    gt12 = apply_h(homography(12), q)
    under = gt12[:, 0] > W - 75
    assert under.sum() > 3 and not tw.visible[12, under].any()
    assert np.all(np.isnan(tw.uv[15, left & ~tw.visible[15]]))


@pytest.mark.parametrize("every, hidden, back", [(4, range(1, 3), 3), (4, range(1, 6), 8), (1, range(1, 6), 6),
                                                 (4, range(1, 20), None)])
def test_a_lost_point_is_looked_for_again_on_a_schedule(every, hidden, back):
    """Points under the occluder mask for the frames `hidden` are lost; once it lifts they are found
    again on the first frame the recovery looks (`tracking.lk_recover_every`): every frame up to that
    many after the last sighting, then every that-many-th; never after `max_gap` (16). The gap in
    between is interpolated and not visible."""
    tex = texture(3)
    imgs = list(frames(24, tex))
    mask = np.zeros((H, W), bool)
    mask[40:-40, 40:-40] = True
    q = gftt_in_mask(imgs[0], mask, 100)
    occ = np.zeros((H, W), bool)
    occ[:, : W // 2] = True
    trk = make_tracker(TrackingConfig(backend="lk", lk_normalize_sigma=0.0, lk_recover_every=every))
    assert trk.recover_every == every and trk.max_gap == 16
    trk.start()
    for t, g in enumerate(imgs):
        trk.feed(t, g, occluder=occ if t in hidden else None)
        if t == 0:
            trk.add_queries(0, q)
    tw = trk.tracks()
    # The points under the mask in every hidden frame, and clear of its edge.
    gt = np.stack([apply_h(homography(t), q) for t in range(len(imgs))])
    left = np.all(gt[list(hidden), :, 0] < W / 2 - 15, axis=0) & np.all(gt[:, :, 0] > 15, axis=0)
    assert left.sum() > 10
    last = hidden[-1] + 1  # the first frame the mask is lifted
    assert not tw.visible[list(hidden)][:, left].any()
    if back is None:  # hidden longer than max_gap: dead
        assert not tw.visible[last:, left].any()
        return
    assert not tw.visible[last:back, left].any()  # not looked for on those frames
    # Most: the last patch seen is matched untransformed, and by frame 8 the view has turned 3°.
    assert tw.visible[back, left].mean() > 0.75
    err = np.linalg.norm(tw.uv[1:back, left] - gt[1:back, left], axis=-1)
    assert np.median(err) < 0.5  # the gap interpolated between the two sightings (smooth motion)


def test_flush_and_restart():
    tex = texture(3)
    imgs = list(frames(11, tex))
    trk = make_tracker(TrackingConfig(window=16, step=8))
    trk.start()
    for t, g in enumerate(imgs):
        trk.feed(100 + t, g)
        if t == 0:
            trk.add_queries(100, gftt_in_mask(g, np.ones((H, W), bool), 20))
    last = trk.flush()
    assert last is not None and last.frames[-1] == 110 and len(last.frames) == 11
    assert trk.flush() is None
    with pytest.raises(ValueError):
        trk.add_queries(5, np.zeros((1, 2)))
    trk.start()
    assert trk.num_tracks == 0 and trk.latest() is None


def test_unknown_backend():
    with pytest.raises(ValueError):
        make_tracker(TrackingConfig(backend="nope"))
    with pytest.raises(RuntimeError, match="use tracking.backend=lk"):
        make_tracker(TrackingConfig(backend="cotracker3"))


def test_lk_window_and_pyramid_come_from_the_config():
    """`tracking.lk_*` reach the tracker, and the pyramid is what follows a fast shift: 30 px a frame is
    beyond a 15-px window on the full image alone, well inside four levels."""
    rng = np.random.default_rng(6)  # texture at several scales, so that the coarse levels see some
    tex = sum(cv2.GaussianBlur(rng.random((480, 640)).astype(np.float32), (0, 0), s) * s for s in (1.5, 4, 12))
    tex = (40 + 180 * (tex - tex.min()) / (tex.max() - tex.min())).astype(np.uint8)
    step = 30
    imgs = [np.ascontiguousarray(tex[100 : 100 + H, 100 + step * t : 100 + step * t + W]) for t in range(3)]
    q = gftt_in_mask(imgs[0], np.pad(np.ones((H - 80, W - 140), bool), ((40, 40), (100, 40))), 40)

    def tracked(**over):
        trk = make_tracker(TrackingConfig(backend="lk", lk_normalize_sigma=0.0, **over))
        trk.start()
        for t, g in enumerate(imgs):
            trk.feed(t, g)
            if t == 0:
                trk.add_queries(0, q)
        tw = trk.tracks()
        err = np.linalg.norm(tw.uv[-1] - (q - [step * (len(imgs) - 1), 0]), axis=1)
        return np.mean(tw.visible[-1] & (err < 0.3)), trk

    share, trk = tracked(lk_win_size=15, lk_max_level=3, lk_iters=20)
    assert isinstance(trk, LKTracker)
    assert trk.win == (15, 15) and trk.max_level == 3 and trk.criteria[1] == 20
    assert share > 0.9
    assert tracked(lk_win_size=15, lk_max_level=0)[0] < 0.2


def test_motion_prior_lets_lk_follow_fast_motion():
    tex = texture(4)
    off = np.array([[1, 0, 160], [0, 1, 120], [0, 0, 1.0]])

    def shift(t):
        return np.array([[1, 0, 45.0 * t], [0, 1, 0], [0, 0, 1.0]])  # 45 px per frame: beyond LK's reach

    imgs = [cv2.warpPerspective(tex, off @ np.linalg.inv(shift(t)), (W, H),
                                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP) for t in range(4)]
    mask = np.zeros((H, W), bool)
    mask[40:-40, 20:120] = True
    q = gftt_in_mask(imgs[0], mask, 60)
    results = {}
    for prior in (None, lambda a, b, uv: uv + np.array([45.0 * (b - a), 0])):
        tw = track(imgs, q, motion_prior=prior)
        gt = apply_h(shift(3), q)
        v = tw.visible[3]
        err = np.median(np.linalg.norm(tw.uv[3, v] - gt[v], axis=1)) if v.any() else 99.0
        results[prior is None] = (v.mean(), err)
    assert results[False][0] > 0.8 and results[False][1] < 0.3  # with the prior
    assert results[True][0] < 0.5  # without it most points are lost


def test_the_prior_is_asked_once_per_point_and_frame():
    """The own-motion term needs c → a, which the frame before asked as its a → b: reused, not asked
    again, so the prior (lifting, transforming and projecting every point) runs once per point and
    frame, and the tracks stay on target."""
    tex = texture(4)
    imgs = [np.ascontiguousarray(tex[120 : 120 + H, 160 + 5 * t : 160 + 5 * t + W]) for t in range(8)]
    mask = np.zeros((H, W), bool)
    mask[40:-40, 40:200] = True
    q = gftt_in_mask(imgs[0], mask, 60)
    asked = []

    def prior(a, b, uv):
        asked.append(len(uv))
        return uv - np.array([5.0 * (b - a), 0])

    tw = track(imgs, q, motion_prior=prior, max_gap=0)
    assert sum(asked) <= len(q) * (len(imgs) - 1)  # once per point and step: no repeat for c → a
    v = tw.visible[-1]
    assert v.mean() > 0.9
    assert np.median(np.linalg.norm(tw.uv[-1, v] - (q[v] - [5.0 * (len(imgs) - 1), 0]), axis=1)) < 0.1


def test_contrast_normalisation_keeps_lk_on_target_under_exposure_changes():
    """Auto-exposure that drifts frame to frame and a shading gradient sliding over the image break LK's
    brightness constancy: raw LK drifts, LK on locally contrast-normalised frames stays on target."""
    tex = texture(3)
    xx = np.mgrid[0:H, 0:W][1].astype(np.float32)
    imgs = []
    for t, g in enumerate(frames(30, tex)):
        gain = 1.0 + 0.25 * np.sin(0.5 * t)  # ±25 % exposure, ±12 % from one frame to the next
        shade = 1.0 + 0.4 * (xx - 2.0 * t) / W  # light falling off across the view, moving with it
        imgs.append(np.clip(g * gain * shade - 20 * np.sin(0.3 * t), 0, 255).astype(np.uint8))
    mask = np.zeros((H, W), bool)
    mask[30:-30, 30:-30] = True
    q = gftt_in_mask(imgs[0], mask, 150)

    def median_error(sigma):
        tw = track(imgs, q, normalize_sigma=sigma)
        errs = []
        for t in range(1, len(imgs)):
            gt = apply_h(homography(t), q)
            inside = (gt[:, 0] > 12) & (gt[:, 0] < W - 12) & (gt[:, 1] > 12) & (gt[:, 1] < H - 12)
            v = tw.visible[t] & inside
            errs.append(np.linalg.norm(tw.uv[t, v] - gt[v], axis=1))
        return float(np.median(np.concatenate(errs))), float(tw.visible[1:].mean())

    raw, raw_vis = median_error(0.0)
    norm, norm_vis = median_error(10.0)
    assert norm < 0.5 and norm < 0.5 * raw
    assert norm_vis >= raw_vis


def test_points_on_a_part_moving_against_the_camera_prior_keep_their_own_velocity():
    """The motion prior predicts a static scene (here: a still camera), while a textured part slides
    over the static background faster and faster (6, 18, 30, 42, 54 px a frame). Started at the
    prior's prediction, LK would have to search 54 px by the last frame; started at the prior plus
    each point's own last step beyond it, only the 12 px of acceleration."""
    bg, part_tex = texture(5), texture(6, size=(120, 140))
    x = np.cumsum([0, 6, 18, 30, 42, 54]).astype(float)  # part offset per frame

    def frame(t):
        img = bg[120:120 + H, 160:160 + W].copy()
        x0 = 20 + int(x[t])
        img[60:180, x0:x0 + 140] = part_tex[:, : min(140, W - x0)]
        return img

    imgs = [frame(t) for t in range(len(x))]
    mask = np.zeros((H, W), bool)
    mask[70:170, 30:150] = True
    q = gftt_in_mask(imgs[0], mask, 60)
    q = q[(q[:, 0] > 30) & (q[:, 0] < 150)]
    tw = track(imgs, q, motion_prior=lambda a, b, uv: uv.astype(float))
    for t in range(1, len(x)):
        v = tw.visible[t]
        assert v.mean() > 0.8, f"frame {t}: {v.mean():.2f} of the points visible"
        err = np.linalg.norm(tw.uv[t, v] - (q[v] + [x[t], 0]), axis=1)
        assert np.median(err) < 0.3, f"frame {t}: median error {np.median(err):.2f} px"


@pytest.mark.parametrize("size", [(480, 640), (121, 163), (30, 41)])
def test_contrast_normalisation_cancels_gain_and_offset(size):
    """Known answers of gain · (I − μ) / (σ_I + floor) + 128, μ and σ_I local: a constant image is 128;
    a stripe pattern 128 + A·sin, finer than σ, has μ = 128 and σ_I = A/√2 and comes out as
    128 + gain·A·sin / (A/√2 + floor); without the floor, a gain and offset change nothing, and faint
    noise is blown up to the full gain, which the floor prevents."""
    H, W = size
    gray = texture(7, size=size)
    out = normalize_contrast(gray, 10)
    assert out.shape == gray.shape and out.dtype == np.uint8
    assert np.array_equal(gray, texture(7, size=size))  # the input is left alone
    assert np.all(normalize_contrast(np.full(size, 93, np.uint8), 10) == 128)

    if min(size) > 60:  # 3σ from the border, where the local statistics see no padding
        inner = np.s_[30:-30, 30:-30]
        A = 48.0
        stripes = np.round(128 + A * np.sin(2 * np.pi * np.broadcast_to(np.arange(W), size) / 8))
        expected = (128 + 40 * (stripes - 128) / (A / np.sqrt(2) + 12))[inner]
        assert np.abs(normalize_contrast(stripes.astype(np.uint8), 10)[inner] - expected).max() <= 1
        half_gain = normalize_contrast(stripes.astype(np.uint8), 10, gain=20)[inner]
        assert np.abs(half_gain - (64 + expected / 2)).max() <= 1

    low = gray // 2 + 10  # 30-120: twice that plus 10 is still exact in uint8
    plain = normalize_contrast(low, 10, floor=0).astype(int)
    assert np.abs(normalize_contrast(2 * low + 10, 10, floor=0).astype(int) - plain).max() <= 1
    if min(size) >= 240:  # a vignette and an exposure ramp that vary slowly at σ = 10 px
        y, xx = np.mgrid[0:H, 0:W]
        vignette = 0.6 + 0.4 * np.exp(-2 * (((xx - W / 2) / W) ** 2 + ((y - H / 2) / H) ** 2))
        shaded = np.clip(1.5 * vignette * low + 20 * xx / W, 0, 255).round().astype(np.uint8)
        diff = np.abs(normalize_contrast(shaded, 10, floor=0).astype(int) - plain)
        assert np.median(diff) <= 1 and np.percentile(diff, 95) <= 2

    noise = np.clip(100 + np.random.default_rng(0).normal(0, 2, size), 0, 255).astype(np.uint8)
    assert normalize_contrast(noise, 10, floor=0).std() == pytest.approx(40, abs=2)  # σ_I ≈ 2 grey levels
    assert normalize_contrast(noise, 10).std() == pytest.approx(40 * 2 / (2 + 12), abs=1)
