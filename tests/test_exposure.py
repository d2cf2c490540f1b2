"""The exposure estimated online (`estimator.tracking.exposure`): the peak of the correlation summed
over frames, and, on a panning camera whose frames are blurred over half of each frame's motion, the
tracker finding that half from its re-alignments alone."""

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.tracking import LKTracker
from estimator.tracking.anchor import line_kernel
from estimator.tracking.exposure import ExposureEstimate
from tests.test_anchor import texture


@settings(max_examples=30, deadline=None)
@given(st.floats(0.2, 0.9), st.integers(0, 2**31 - 1))
def test_the_estimate_is_the_peak_of_the_summed_correlation(true, seed):
    """Correlations that fall off quadratically about `true`, with noise per track and per frame: the
    parabola through the best grid point finds it between the grid's points (inside the grid: at its
    ends the estimate is the end)."""
    rng = np.random.default_rng(seed)
    est = ExposureEstimate(min_frames=6, min_tracks=10)
    for _ in range(6):
        ncc = 0.95 - (est.grid[:, None] - true) ** 2 + rng.normal(0, 0.005, (len(est.grid), 40))
        ncc[:, :5] = np.nan  # tracks without a template: left out at every exposure
        est.add(ncc)
    assert est.value is not None and abs(est.value - true) < 0.03


def test_frames_that_tell_little_are_not_used_and_later_ones_refine_the_estimate():
    est = ExposureEstimate(min_frames=2, every=3, min_tracks=10, min_motion=4.0)
    assert not est.wants(np.array([2.0, 2.0]), 50)  # kernels under 2 px at any exposure
    assert not est.wants(np.array([10.0, 0.0]), 5)  # too few tracks
    assert est.wants(np.array([10.0, 0.0]), 50)
    peaked = np.tile(-np.abs(est.grid - 0.4)[:, None], (1, 20))
    est.add(peaked[:, :5])  # fewer tracks than needed: ignored
    assert est.frames_used == 0 and est.value is None
    est.add(peaked)
    assert est.value is None  # one frame is not enough
    est.add(peaked)
    assert abs(est.value - 0.4) < 1e-9
    # With a value, one eligible frame in `every` is scored.
    assert [est.wants(np.array([10.0, 0.0]), 50) for _ in range(6)].count(True) == 2
    for _ in range(4):  # later frames peaking elsewhere move the estimate towards them
        est.add(np.tile(-np.abs(est.grid - 0.8)[:, None], (1, 20)))
    assert 0.6 < est.value <= 0.8


def test_the_tracker_finds_the_exposure_of_a_panning_camera():
    """A camera panning at 4–16 px a frame, each frame blurred over half of its motion, queried on its
    sharp first frame and on a blurred later one: the exposure the tracker estimates from its
    re-alignments is within 0.1 of a half, and its tracks are then as accurate as with the exposure
    given."""
    big = texture(11, (700, 1600)).astype(np.float32)
    rng = np.random.default_rng(3)
    steps = rng.uniform(4.0, 16.0, 40)
    x = np.concatenate([[0.0], np.cumsum(steps)])
    exposure = 0.5

    def frame(i):
        im = cv2.warpAffine(big, np.float32([[1, 0, -x[i]], [0, 1, 0]]), (640, 480), flags=cv2.INTER_LINEAR)
        if i:
            ker = line_kernel(np.array([-exposure * steps[i - 1], 0.0]), 40.0)
            if ker is not None:
                im = cv2.filter2D(im, -1, ker, borderType=cv2.BORDER_REFLECT)
        return np.clip(im + np.random.default_rng(i).normal(0, 2, im.shape), 0, 255).astype(np.uint8)

    q = np.stack([rng.uniform(40, 600, 150), rng.uniform(40, 440, 150)], 1).astype(np.float32)
    result = {}
    for name, kw in (("estimated", dict(estimate_exposure=True)), ("given", dict(blur_exposure=exposure))):
        trk = LKTracker(step=4, anchor_radius=10, normalize_sigma=10.0, **kw)
        trk.motion_prior = lambda a, b, uv: uv - np.array([x[b] - x[a], 0.0])  # the camera's motion
        for i in range(len(x)):
            trk.feed(i, frame(i))
            if i in (0, 20):
                trk.add_queries(i, q)
        trk.flush()
        tw = trk.tracks()
        start = np.array([0] * len(q) + [20] * len(q))
        base = np.concatenate([q, q])
        true = base[None] - np.stack([x[:, None] - x[start][None], np.zeros((len(x), len(base)))], 2)
        err = np.linalg.norm(tw.uv - true, axis=2)
        late = np.arange(len(x))[:, None] >= 30  # after the estimate, whichever way it came
        result[name] = (trk.exposure, np.median(err[tw.visible & late]))
    assert abs(result["estimated"][0] - exposure) < 0.1
    assert result["estimated"][1] < 1.5 * result["given"][1] + 0.02
