"""CoTracker3 online adapter: install message, online-call bookkeeping (an oracle model that obeys the
online contract, runs without the package), and the real network with random weights (needs `cotracker`
on the path; skipped otherwise — no trained weights exist here, so no accuracy is tested)."""

import sys

import numpy as np
import pytest
import torch

from estimator.config import TrackingConfig
from estimator.tracking import make_tracker
from estimator.tracking.cotracker import INSTALL_HINT, CoTrackerTracker, CoTrackerUnavailable

W, H = 150, 100  # not proportional to the model's input: x and y scale differently
VEL = np.array([1.0, 0.5])  # oracle motion, model pixels per frame


def test_missing_package_names_the_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "cotracker", None)  # import cotracker -> ImportError
    monkeypatch.setitem(sys.modules, "cotracker.predictor", None)
    with pytest.raises(CoTrackerUnavailable) as e:
        make_tracker(TrackingConfig(backend="cotracker3", checkpoint="/some/scaled_online.pth"))
    assert INSTALL_HINT in str(e.value) and "cotracker3" in str(e.value)
    assert "pip install 'cotracker @ git+https://github.com/facebookresearch/co-tracker'" in str(e.value)
    assert isinstance(e.value, RuntimeError)


def test_step_must_be_half_the_window():
    with pytest.raises(ValueError, match="window/2"):
        CoTrackerTracker(window=16, step=4, model=OracleOnline())


class OracleOnline(torch.nn.Module):
    """Obeys CoTracker3's online contract (window S, step S/2, queries (t, x, y) fixed at the first
    call, predictions accumulated over calls, inputs ≤ S frames, a later call > S/2 frames) and "tracks"
    perfectly: every frame's intensity encodes its segment frame k, and a point moves by VEL model px
    per frame. So the adapter's output says exactly which frame it fed where, and how it scaled."""

    model_resolution = (48, 64)

    def __init__(self, window=16):
        super().__init__()
        self.window_len = window
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.calls = []  # shared by the adapter's shallow copies: (id(state), ind, T, frame values)

    def init_video_online_processing(self):
        self.online_ind = 0
        self.online_coords_predicted = None
        self.online_seen = {}  # model time -> encoded frame

    def forward(self, video, queries, iters=4, is_online=False):
        B, T, C, Hh, Ww = video.shape
        S, step = self.window_len, self.window_len // 2
        assert is_online and C == 3 and T <= S and (Hh, Ww) == self.model_resolution
        ind = self.online_ind
        if self.online_coords_predicted is not None:
            assert T > step, "a later online call must bring new frames"
        k = video[0, :, 0].mean(dim=(1, 2)) / 2.0  # frame k is stored with intensity 2k
        self.calls.append((id(self), ind, T, k.round().int().tolist()))
        for i in range(T):
            self.online_seen[ind + i] = float(k[i])
        N = queries.shape[1]
        coords = torch.zeros(1, ind + T, N, 2)
        if self.online_coords_predicted is not None:
            coords[:, :ind] = self.online_coords_predicted[:, :ind]
        for n in range(N):
            tq, xy = int(queries[0, n, 0]), queries[0, n, 1:]
            if tq not in self.online_seen:
                continue  # not yet active (its frame is beyond this window)
            for i in range(T):
                dk = float(k[i]) - self.online_seen[tq]
                coords[0, ind + i, n] = xy + dk * torch.as_tensor(VEL, dtype=torch.float32)
        self.online_ind += step
        self.online_coords_predicted = coords
        vis = torch.ones(1, ind + T, N)
        return coords, vis, vis.clone(), None


def encoded(k):
    return np.full((H, W), 2 * k, dtype=np.uint8)


def expected(q, qf, t, scale):
    return q + (t - qf) * VEL / scale


def test_oracle_cadence_frames_and_scaling():
    model = OracleOnline()
    trk = CoTrackerTracker(model=model)
    scale = np.array([(64 - 1) / (W - 1), (48 - 1) / (H - 1)])
    q0 = np.array([[20.0, 30.0], [100.0, 60.0]])
    q1 = np.array([[50.0, 50.0]])
    q2 = np.array([[70.0, 20.0]])
    out = {}
    for k in range(21):
        occ = None
        if k == 13:  # the first query's oracle position at frame 13 is hidden
            occ = np.zeros((H, W), dtype=bool)
            p = np.rint(expected(q0[0], 0, 13, scale)).astype(int)
            occ[p[1] - 2 : p[1] + 3, p[0] - 2 : p[0] + 3] = True
        win = trk.feed(100 + k, encoded(k), occluder=occ)
        if win is not None:
            out[k] = win
        if k == 0:
            assert list(trk.add_queries(100, q0)) == [0, 1]
        if k == 9:
            assert list(trk.add_queries(109, q1)) == [2]
        if k == 15:
            assert list(trk.add_queries(115, q2)) == [3]
    # A window every `step` frames, the last `window` frames each; flush completes the partial chunk.
    assert sorted(out) == [7, 15]
    assert list(out[7].frames) == list(range(100, 108))
    assert list(out[15].frames) == list(range(100, 116))
    assert out[15].uv.shape == (16, 3, 2) and out[15].visible.shape == (16, 3)  # q2 comes after
    last = trk.flush()
    assert last is not None and list(last.frames) == list(range(105, 121))
    assert trk.flush() is None
    tw = trk.tracks()
    assert tw.uv.shape == (21, 4, 2) and list(tw.frames) == list(range(100, 121))
    assert list(trk.query_frames()) == [100, 100, 109, 115]
    # Every track covers the whole segment (late ones by the backward pass), at the oracle's positions
    # scaled back to the original size.
    for n, (q, qf) in enumerate([(q0[0], 0), (q0[1], 0), (q1[0], 9), (q2[0], 15)]):
        for t in range(21):
            np.testing.assert_allclose(tw.uv[t, n], expected(q, qf, t, scale), atol=1e-3,
                                       err_msg=f"track {n} frame {t}")
    assert tw.visible.sum() == 4 * 21 - 1 and not tw.visible[13, 0]
    # The first chunk's window starts 8 frames before the segment (copies of frame 0), then every
    # state advances by one 16-frame call per chunk on the same grid; forward calls never run backwards.
    states = {}
    for sid, ind, T, ks in model.calls:
        states.setdefault(sid, []).append((ind, T, ks))
    fwd0 = states[model.calls[0][0]]
    assert fwd0[0] == (0, 16, [0] * 9 + list(range(1, 8)))
    assert fwd0[1] == (8, 16, list(range(0, 16)))
    assert [c[:2] for c in fwd0] == [(0, 16), (8, 16), (16, 13)]
    assert fwd0[2][2] == list(range(8, 21))
    # The frame-9 group: forward from frame 0 on the grid, backward over frames 9..0 reversed.
    backs = [c for c in states.values() if c[0][2][0] == 9]
    assert len(backs) == 1 and backs[0] == [(0, 10, list(range(9, -1, -1)))]
    latest = trk.latest()
    assert latest[0] == 120 and latest[1].shape == (4, 2)


def test_flush_of_a_short_segment_uses_one_partial_call():
    model = OracleOnline()
    trk = CoTrackerTracker(model=model)
    for k in range(5):
        assert trk.feed(k, encoded(k)) is None
        if k == 2:
            trk.add_queries(2, np.array([[10.0, 10.0]]))
    assert trk.latest() is None
    win = trk.flush()
    assert list(win.frames) == list(range(5)) and np.all(np.isfinite(win.uv))
    assert [c[1:] for c in model.calls if c[2] == 5] == [(0, 5, [0, 1, 2, 3, 4])]  # forward
    assert [c[1:] for c in model.calls if c[2] == 3] == [(0, 3, [2, 1, 0])]  # backward
    with pytest.raises(RuntimeError, match="start"):
        trk.feed(5, encoded(5))
    trk.start()
    assert trk.num_tracks == 0 and trk.feed(0, encoded(0)) is None


def test_without_backward_frames_before_the_query_stay_unknown():
    trk = CoTrackerTracker(model=OracleOnline(), backward=False)
    for k in range(16):
        trk.feed(k, encoded(k))
        if k == 5:
            trk.add_queries(5, np.array([[10.0, 10.0]]))
    tw = trk.tracks()
    assert np.all(np.isnan(tw.uv[:5, 0])) and not tw.visible[:5, 0].any()
    assert np.all(np.isfinite(tw.uv[5:, 0]))


# -- the real network, random weights -------------------------------------------------------------

@pytest.fixture(scope="module")
def cotracker():
    pytest.importorskip("cotracker")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the test machine is small and shared
    yield
    torch.set_num_threads(threads)


def texture(seed=0):
    rng = np.random.default_rng(seed)
    import cv2

    base = cv2.resize(rng.random((H // 5, W // 5)).astype(np.float32), (W + 40, H + 40))
    return (40 + 180 * base).astype(np.uint8)


@pytest.fixture(scope="module")
def random_run(cotracker):
    """20 frames of a texture sliding right, queries on frames 0 and 9, an occluder on frames 12..13,
    at a small model input (96×128) and one refinement iteration so it runs in seconds on a CPU. The
    untrained network's visibility is near 0 everywhere, so the threshold is set below any probability:
    what hides a point then is only the image border and the occluder."""
    trk = CoTrackerTracker(random_weights=True, interp_shape=(96, 128), iters=1, vis_thresh=-1.0)
    tex = texture()
    occ = np.zeros((H, W), dtype=bool)
    occ[:, : W // 2] = True  # the left half
    wins = {}
    for k in range(20):
        win = trk.feed(k, tex[20:20 + H, 20 - k : 20 - k + W].copy(), occluder=occ if k in (12, 13) else None)
        if win is not None:
            wins[k] = win
        if k == 0:
            trk.add_queries(0, np.array([[30.0, 40.0], [120.0, 60.0], [75.0, 50.0]]))
        if k == 9:
            trk.add_queries(9, np.array([[60.0, 30.0], [100.0, 80.0]]))
    wins["flush"] = trk.flush()
    return trk, wins


def test_random_weights_shapes_ids_cadence(random_run):
    trk, wins = random_run
    assert sorted(k for k in wins if k != "flush") == [7, 15]
    assert wins[7].uv.shape == (8, 3, 2) and wins[15].uv.shape == (16, 5, 2)
    assert list(wins["flush"].frames) == list(range(4, 20))
    tw = trk.tracks()
    assert tw.uv.shape == (20, 5, 2) and tw.visible.dtype == bool
    assert list(trk.query_frames()) == [0, 0, 0, 9, 9]
    # Every track has an estimate in every frame: forward from its keyframe, backward before it.
    assert np.all(np.isfinite(tw.uv))
    np.testing.assert_allclose(tw.uv[9, 3:], [[60.0, 30.0], [100.0, 80.0]])
    np.testing.assert_allclose(tw.uv[0, :3], [[30.0, 40.0], [120.0, 60.0], [75.0, 50.0]])


def test_random_weights_occluder_hides(random_run):
    trk, _ = random_run
    tw = trk.tracks()
    inside = (tw.uv[..., 0] >= 0) & (tw.uv[..., 0] <= W - 1) & (tw.uv[..., 1] >= 0) & (tw.uv[..., 1] <= H - 1)
    on_left = np.rint(tw.uv[..., 0]) < W // 2
    hidden = np.zeros_like(inside)
    hidden[[12, 13]] = on_left[[12, 13]]
    assert hidden.sum() >= 4  # the test means something: tracks do pass behind the occluder
    np.testing.assert_array_equal(tw.visible, inside & ~hidden)


def test_random_weights_output_is_scaled_to_the_frame(cotracker):
    """The adapter's positions are the raw network's on the same input, scaled from 128×96 back to
    150×100 (align_corners: pixel 0 -> 0, W-1 -> Wi-1)."""
    tex = texture()
    frames = [tex[20:20 + H, 20 - k : 20 - k + W].copy() for k in range(8)]
    trk = CoTrackerTracker(random_weights=True, interp_shape=(96, 128), iters=1)
    state = trk._fresh_state()  # the same weights, its own online buffers
    win = None
    for k in range(8):
        win = trk.feed(k, frames[k])
        if k == 0:
            trk.add_queries(0, np.array([[30.0, 40.0]]))
    assert win is not None

    def small(f):
        t = torch.tensor(f, dtype=torch.float32)[None, None]
        return torch.nn.functional.interpolate(t, (96, 128), mode="bilinear", align_corners=True)[0, 0]

    # The first chunk's window: 8 copies of frame 0, then frames 0..7; the query at model time 8.
    video = torch.stack([small(f) for f in [frames[0]] * 8 + frames])[None, :, None].expand(-1, -1, 3, -1, -1)
    q = torch.tensor([[[8.0, 30 * 127 / 149, 40 * 95 / 99]]])
    with torch.no_grad():
        coords = state(video=video, queries=q, iters=1, is_online=True)[0]
    raw = coords[0, 8:, 0].numpy() * np.array([149 / 127, 99 / 95])
    np.testing.assert_allclose(win.uv[1:, 0], raw[1:], rtol=1e-5, atol=1e-3)


def test_checkpoint_loads_weights_only(tmp_path, cotracker):
    from cotracker.predictor import CoTrackerOnlinePredictor

    src = CoTrackerOnlinePredictor(checkpoint=None).model
    with torch.no_grad():
        src.corr_mlp.fc1.bias.fill_(0.125)  # differs from a freshly built model
    sd = src.state_dict()
    for i, payload in enumerate([sd, {"model": sd}]):
        path = tmp_path / f"online{i}.pth"
        torch.save(payload, path)
        trk = make_tracker(TrackingConfig(backend="cotracker3", checkpoint=str(path)))
        assert isinstance(trk, CoTrackerTracker)
        assert torch.all(trk.model.corr_mlp.fc1.bias == 0.125)
        for k, v in trk.model.state_dict().items():
            assert torch.equal(v, sd[k]), k
    # A pickle with arbitrary objects is refused (weights_only).
    bad = tmp_path / "bad.pth"
    torch.save({"model": sd, "cfg": Exotic()}, bad)
    with pytest.raises(CoTrackerUnavailable, match="weights-only"):
        CoTrackerTracker(checkpoint=str(bad))
    with pytest.raises(CoTrackerUnavailable, match="no such file"):
        CoTrackerTracker(checkpoint=str(tmp_path / "missing.pth"))
    with pytest.raises(CoTrackerUnavailable, match="tracking.checkpoint"):
        make_tracker(TrackingConfig(backend="cotracker3"))


class Exotic:
    pass


@pytest.mark.slow
def test_default_input_size_one_chunk(tmp_path, cotracker):
    """The configured path end to end: make_tracker, a saved checkpoint, the model's own 384×512 input
    and 6 iterations; one chunk (one window call, ~a minute on the shared 2-core CPU)."""
    from cotracker.predictor import CoTrackerOnlinePredictor

    path = tmp_path / "scaled_online.pth"
    torch.save(CoTrackerOnlinePredictor(checkpoint=None).model.state_dict(), path)
    trk = make_tracker(TrackingConfig(backend="cotracker3", checkpoint=str(path)))
    assert trk.interp_shape == (384, 512) and trk.iters == 6
    tex = texture(1)
    win = None
    for k in range(8):
        win = trk.feed(k, tex[20:20 + H, 20 - k : 20 - k + W].copy())
        if k == 0:
            trk.add_queries(0, np.array([[30.0, 40.0], [120.0, 60.0]]))
    assert win is not None and win.uv.shape == (8, 2, 2) and np.all(np.isfinite(win.uv))
    assert trk.latest()[0] == 7


def test_cli_without_the_package_exits_2(monkeypatch, tum_seq, capsys):
    from streamer.cli import main

    monkeypatch.setitem(sys.modules, "cotracker", None)
    monkeypatch.setitem(sys.modules, "cotracker.predictor", None)
    assert main(["--quiet", "run", str(tum_seq), "--tracker", "cotracker3", "--rerun", "none"]) == 2
    err = capsys.readouterr().err
    assert "tracking.backend=cotracker3" in err and INSTALL_HINT in err
