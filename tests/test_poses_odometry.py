"""Odometry providers (KISS-ICP, Open3D RGB-D) on a generated sequence: accuracy at loose bounds (the
acceptance figures are measured on full sequences, see the issue note), the world anchor, camera-frame
conventions, masking, and frames without usable depth."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frame import Frame
from estimator.geometry import se3_exp
from streamer.config import OdometryConfig
from streamer.poses.base import Exclusion
from streamer.poses.kiss_icp import KissIcpPoses, depth_to_points
from streamer.poses.metrics import ate
from streamer.poses.open3d import Open3dOdometryConfig, Open3dPoses

N = 36


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from streamer.sources.arti4d import Arti4DSequence
    from streamer.synth import generate

    path = generate(tmp_path_factory.mktemp("odo") / "odo", scene="kitchen", preset="easy", seed=5,
                    frames=N, size=(320, 240), progress=False)
    return Arti4DSequence(path)


def run(provider, seq, exclude=None):
    T = []
    for i in range(len(seq)):
        f = seq[i]
        est = provider(f, Exclusion(f.hand_mask if exclude is None else exclude))
        T.append(est.T_wc if est.T_wc is not None else np.full((4, 4), np.nan))
    return np.array(T)


def test_depth_to_points_known_answer():
    K = np.array([[100.0, 0, 10.0], [0, 200.0, 5.0], [0, 0, 1]])
    depth = np.zeros((11, 21), np.float32)
    depth[5, 10] = 2.0  # the principal point
    depth[7, 20] = 1.0  # (u, v) = (20, 7)
    depth[0, 0] = np.nan
    p = depth_to_points(depth, K)
    np.testing.assert_allclose(sorted(map(tuple, p)), sorted([(0.0, 0.0, 2.0), (0.1, 0.01, 1.0)]), atol=1e-12)
    exclude = np.zeros_like(depth, bool)
    exclude[7, 20] = True
    np.testing.assert_allclose(depth_to_points(depth, K, exclude=exclude), [[0.0, 0.0, 2.0]], atol=1e-12)
    assert len(depth_to_points(depth, K, min_range=2.5)) == 0
    assert len(depth_to_points(depth, K, max_range=1.5)) == 1


@pytest.mark.parametrize("make", [KissIcpPoses, Open3dPoses], ids=["kiss-icp", "open3d"])
def test_first_pose_anchors_the_world(make, seq):
    f = seq[0]
    assert np.allclose(make()(f).T_wc, f.T_wc)  # the frame's ground truth
    assert np.allclose(make()(f.with_pose(None)).T_wc, np.eye(4))
    T0 = se3_exp(np.r_[0.1, 0.2, 0.3, 1, 2, 3])
    assert np.allclose(make(T_w_c0=T0)(f).T_wc, T0)


@pytest.mark.parametrize("make", [KissIcpPoses, Open3dPoses], ids=["kiss-icp", "open3d"])
def test_no_depth_is_unknown_with_a_reason(make, seq):
    f = seq[0]
    empty = Frame(0, f.timestamp, f.rgb, np.zeros_like(f.depth), f.K, f.T_wc)
    est = make()(empty)
    assert est.T_wc is None and "depth" in est.reason


def test_kiss_icp_tracks_a_generated_sequence(seq):
    T = run(KissIcpPoses(OdometryConfig()), seq)
    a = ate(T, seq.gt.T_wc)
    assert a.frames == N
    # Loose: KISS-ICP is geometric only and this view is mostly planar (issue note has the figures).
    assert a.percent < 15.0, a
    # Anchored at the first ground-truth pose, so even unaligned the error is drift, not a frame
    # convention mismatch (a flipped axis would put the path metres away).
    assert ate(T, seq.gt.T_wc, align=False).rmse < 0.1


def test_open3d_tracks_a_generated_sequence(seq):
    T = run(Open3dPoses(), seq)
    a = ate(T, seq.gt.T_wc)
    assert a.frames == N
    assert a.percent < 6.0, a
    assert ate(T, seq.gt.T_wc, align=False).rmse < 0.05


def test_open3d_tracks_a_vga_sequence_at_half_resolution(tmp_path):
    """640×480: frames are tracked on the 160×120 images, the full 320×240 alignment is the exception
    (keyframes are refined by it)."""
    from streamer.sources.arti4d import Arti4DSequence
    from streamer.synth import generate

    vga = Arti4DSequence(generate(tmp_path / "vga", scene="kitchen", preset="easy", seed=5, frames=N,
                                  size=(640, 480), progress=False))
    p = Open3dPoses()
    T = run(p, vga)
    assert p.aligner.coarse and np.asarray(vga[0].depth).shape == (480, 640)
    assert p.full_resolution <= N // 6, p.full_resolution
    assert ate(T, vga.gt.T_wc).percent < 2.0 and ate(T, vga.gt.T_wc, align=False).rmse < 0.01


def test_masking_everything_but_a_sliver_degrades_gracefully(seq):
    """Odometry must not crash or return garbage transforms when the exclusion leaves little depth."""
    exclude = np.ones(seq[0].depth.shape, bool)
    exclude[:, :4] = False  # a 4-pixel column: too few points for either method
    for make in (KissIcpPoses, Open3dPoses):
        p = make()
        p(seq[0])
        est = p(seq[1], Exclusion(exclude))
        assert est.T_wc is None or np.isfinite(est.T_wc).all()


def test_open3d_falls_back_to_the_core_of_an_exclusion_that_leaves_too_little(seq):
    """An exclusion that leaves a 4-pixel column cannot be aligned on; its core (here nothing beyond the
    hand) is excluded alone then, and tracking goes on. Without a core the same frames have no pose."""
    tight = np.ones(seq[0].depth.shape, bool)
    tight[:, :4] = False
    for with_core in (True, False):
        p = Open3dPoses()
        p(seq[0])
        for i in range(1, 6):
            f = seq[i]
            est = p(f, Exclusion(tight, np.zeros_like(tight) if with_core else None))
            if with_core:
                assert est.T_wc is not None, i
                assert np.linalg.norm(est.T_wc[:3, 3] - f.T_wc[:3, 3]) < 0.02, i
            else:
                assert est.T_wc is None, i
        assert p.core_only == (5 if with_core else 0)


@pytest.mark.slow
def test_acceptance_scale_sequence(tmp_path):
    """A full-size generated sequence with a real interaction: Open3D within the acceptance bound
    (2 % of path on easy) when the operated part is masked, KISS-ICP within a loose one."""
    from pathlib import Path

    from streamer.commands.odometry import OracleExclusion, estimate_trajectory
    from streamer.sources.arti4d import Arti4DSequence
    from streamer.synth import generate

    path = generate(tmp_path / "acc", scene="lab", preset="easy", seed=11, frames=200, progress=False)
    source = Arti4DSequence(path)
    oracle = OracleExclusion(Path(path), source.timestamps)
    for make, bound in ((Open3dPoses, 2.0), (KissIcpPoses, 8.0)):
        _, T, _, _ = estimate_trajectory(source, make(OdometryConfig()), exclude=oracle)
        a = ate(T, source.gt.T_wc)
        assert a.frames == len(source) and a.percent <= bound, (make.__name__, a.percent)


def test_open3d_revisits_kept_keyframes_when_the_camera_comes_back(seq):
    """Out and back along the same path, with a small keyframe radius so that this short sequence spans
    several keyframes: on the way back the camera aligns to the keyframes it kept, needs no new ones,
    and ends where it started to within 0.3° and 8 mm (measured 0.09–0.10°, 1–5 mm over runs: Open3D is
    not deterministic; without kept keyframes 0.37–0.66°, 3–10 mm and twice the keyframes)."""
    order = list(range(N)) + list(range(N - 2, -1, -1))
    counts, E = {}, {}
    for kept in (100, 0):
        p = Open3dPoses(Open3dOdometryConfig(kf_translation=0.02, kf_rotation_deg=2.0, max_keyframes=kept))
        T = [p(seq[i], Exclusion(seq[i].hand_mask)).T_wc for i in order]
        counts[kept] = (p.revisits, p.keyframes)
        # Rigid poses: Open3D's float32 rotations, chained, drifted 3 % off orthonormal on this path.
        R = np.array(T)[:, :3, :3]
        np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
        E[kept] = np.linalg.inv(seq.gt.T_wc[0]) @ T[-1]  # back at the first view, anchored at its truth
    assert counts[100][0] >= 3 and counts[0][0] == 0 and counts[100][1] < counts[0][1]
    assert np.linalg.norm(E[100][:3, 3]) < 0.008
    assert np.degrees(np.arccos(np.clip((np.trace(E[100][:3, :3]) - 1) / 2, -1, 1))) < 0.3


def test_open3d_after_a_blind_gap_a_weak_alignment_is_not_a_pose(seq):
    """After frames without depth the camera may have turned far, and a weak overlap with the last view
    is then a wrong basin, not a pose. A mirrored view (no rigid motion produces it, so any pose would be
    wrong) must come back unknown; the real view, seen again, is tracked again."""
    import dataclasses

    p = Open3dPoses()
    for i in range(5):
        assert p(seq[i], Exclusion(seq[i].hand_mask)).T_wc is not None
    blind = dataclasses.replace(seq[5], depth=np.zeros_like(seq[5].depth))
    assert p(blind).T_wc is None and "valid depth" in p(blind).reason
    f = seq[6]
    mirrored = dataclasses.replace(f, rgb=np.ascontiguousarray(f.rgb[:, ::-1]),
                                   depth=np.ascontiguousarray(f.depth[:, ::-1]), hand_mask=None)
    assert p(mirrored).T_wc is None
    assert p(seq[7], Exclusion(seq[7].hand_mask)).T_wc is not None


class _Kitchen:
    """Frames rendered directly from the generator's kitchen (seed 3, 320×240), with the sensor's depth
    noise: for cases no generated sequence isolates. The first frame rendered carries its true pose,
    which anchors the odometry's world."""

    def __init__(self):
        from streamer.synth.camera import intrinsics
        from streamer.synth.render import Renderer
        from streamer.synth.scene import build_scene

        self.scene = build_scene("kitchen", 3, hard=False)
        self.K = intrinsics(320, 240)
        self.renderer = Renderer(self.scene, self.K, (320, 240))
        self.rng = np.random.default_rng(0)
        self.count = 0

    def frame(self, T_wc: np.ndarray, theta: np.ndarray | None = None):
        """(Frame, the render's per-pixel owner) at T_wc with part states theta (None: all shut)."""
        theta = np.zeros(len(self.scene.parts)) if theta is None else theta
        r = self.renderer.render(T_wc, theta, None)
        z = np.where(np.isfinite(r.z), r.z, 0.0).astype(np.float32)
        z += (self.rng.normal(0.0, 0.0015, z.shape) * (z > 0)).astype(np.float32)
        rgb = (np.clip(r.color, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8)
        i, self.count = self.count, self.count + 1
        return Frame(index=i, timestamp=i / 15, rgb=rgb, depth=z, K=self.K,
                     T_wc=T_wc if i == 0 else None), r.owner


def _drawer_pull(frames: int = 25, pull_per_frame: float = 0.015):
    """A static camera 0.6 m in front of and 0.35 m above a kitchen drawer (320×240), which stays shut
    for 4 frames and is then pulled out `pull_per_frame` m a frame. Returns the frames (the first one
    carries the true pose, which anchors the world), the true T_wc, and the drawer's pixels at rest:
    what a hull of points tracked on its front covers, which leaves out the box behind the front and the
    front's growth as it comes closer."""
    import cv2

    from streamer.synth.camera import look_at
    from streamer.synth.geometry import rt

    kitchen = _Kitchen()
    parts = kitchen.scene.parts
    k = next(i for i, p in enumerate(parts) if p.type == "prismatic")
    c = parts[k].center + 0.6 * parts[k].normal + np.array([0.0, 0.0, 0.35])
    T_wc = rt(look_at(c, parts[k].center + 0.15 * parts[k].normal), c)
    out, rest = [], None
    for i in range(frames + 1):
        theta = np.zeros(len(parts))
        theta[k] = pull_per_frame * max(0, i - 4)
        frame, owner = kitchen.frame(T_wc, theta)
        out.append(frame)
        if i == 0:
            rest = cv2.dilate((owner == k).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    return out, T_wc, rest


def test_open3d_drops_what_disagrees_with_the_static_scene_while_a_part_moves():
    """The exclusion mask misses part of a moving drawer (its box, its front's growth): the odometry must
    not follow it. Frames are checked against the last keyframe taken while little was excluded, and
    pixels that no longer agree with that static scene are left out. Measured: the static camera's
    estimate stays within 2–4 mm over 31 cm of pull with the check, and follows the drawer by 103 mm
    without it."""
    frames, T_wc, rest = _drawer_pull()
    drift = {}
    for threshold in (0.0, 0.02):
        p = Open3dPoses(Open3dOdometryConfig(moving_threshold=threshold))
        errors = []
        for f in frames:
            est = p(f, Exclusion(rest))
            assert est.T_wc is not None, est.reason
            errors.append(np.linalg.norm(est.T_wc[:3, 3] - T_wc[:3, 3]))
        drift[threshold] = max(errors)
        if threshold > 0:
            assert p.moving_pixels > 0
    assert drift[0.0] > 0.03, drift  # the failure this guards against is real here
    assert drift[0.02] < 0.01, drift


def test_open3d_references_put_back_what_the_exclusion_added_where_nothing_moved():
    """What an exclusion adds to its core (a part's plane region) is left out of the frame being aligned
    but put back into the frame as a reference (the next frames' previous frame or keyframe) where it
    agrees with the last clean keyframe: a static surface taken with the region would otherwise be
    lost to every later alignment (office easy 4: 25 mm off). The pulled drawer, which no longer
    agrees, stays out of the reference too."""
    frames, T_wc, rest = _drawer_pull(frames=12)
    moved = np.abs(frames[-1].depth - frames[0].depth) > 0.03
    band = np.zeros_like(rest)
    band[: rest.shape[0] // 4] = True
    static = band & ~rest & ~moved & (frames[0].depth > 0)
    exclude, core = rest | static, np.zeros_like(rest)
    p = Open3dPoses()
    p(frames[0])  # the clean keyframe: nothing excluded
    for f in frames[1:]:
        est = p(f, Exclusion(exclude, core))
        assert est.T_wc is not None and np.linalg.norm(est.T_wc[:3, 3] - T_wc[:3, 3]) < 0.01
    ref = p._prev[0]
    s = p.aligner.downscale
    h, w = ref.depth.shape
    ds = lambda m: m[s // 2 :: s, s // 2 :: s][:h, :w]  # noqa: E731
    assert static.sum() > 2000 and np.mean(ref.depth[ds(static)] > 0) > 0.95
    pulled = ds(rest & moved)
    assert pulled.sum() > 200 and np.mean(ref.depth[pulled] > 0) < 0.05
    # The frame itself was aligned without either.
    cur = p.aligner.view(frames[-1], exclude)
    assert not (cur.depth[ds(static)] > 0).any()


def test_open3d_after_a_long_covered_view_the_same_place_resumes_the_first_map(seq):
    """A hand over the lens for longer than `reset_after` frames is no reason for a new map: the view
    after it is tried against the last tracked frame and the kept keyframes first."""
    import dataclasses

    p = Open3dPoses(Open3dOdometryConfig(reset_after=3))
    for i in range(4):
        p(seq[i], Exclusion(seq[i].hand_mask))
    for i in range(4, 12):
        assert p(dataclasses.replace(seq[i], depth=np.zeros_like(seq[i].depth))).T_wc is None
    est = p(seq[12], Exclusion(seq[12].hand_mask))
    assert est.T_wc is not None and est.map == 0 and p.maps.resets == 0
    assert np.linalg.norm(est.T_wc[:3, 3] - seq.gt.T_wc[12][:3, 3]) < 0.02


def test_open3d_relocalises_after_a_jump_beyond_the_dense_basin():
    """A handheld camera can turn and shift more in one frame than the dense pyramid converges from
    (or move on while frames are lost). Both dense starts then land in a wrong basin whose geometry still
    fits — sliding along the wall it faces — and the old odometry accepted it. Sparse ORB matches, lifted
    with depth and solved by PnP RANSAC, need no start; refined densely, the photometric disagreement
    picks them. Measured (kitchen wall 1.4 m away): 99 and 376 mm wrong without, 1.5–3 mm with."""
    from estimator.geometry import se3_inv
    from streamer.synth.camera import look_at
    from streamer.synth.geometry import rt

    kitchen = _Kitchen()
    part = kitchen.scene.parts[0]
    c = part.center + 1.4 * part.normal + np.array([0.0, 0.0, 0.3])
    T0 = rt(look_at(c, part.center), c)
    first = kitchen.frame(T0)[0]  # carries the true pose, which anchors each provider's world

    axis = np.array([0.3, 1.0, 0.1]) / np.linalg.norm([0.3, 1.0, 0.1])
    direction = np.array([1.0, 0.2, 0.1]) / np.linalg.norm([1.0, 0.2, 0.1])
    for step, deg in ((0.1, 5.0), (0.2, 10.0)):
        T1 = T0 @ se3_exp(np.r_[np.radians(deg) * axis, step * direction])
        frames = [first, kitchen.frame(T1)[0]]
        error = {}
        for relocalise in (False, True):
            p = Open3dPoses(Open3dOdometryConfig(relocalise=relocalise))
            p(frames[0])
            est = p(frames[1])
            error[relocalise] = np.inf if est.T_wc is None else np.linalg.norm((se3_inv(T1) @ est.T_wc)[:3, 3])
            if relocalise:
                assert p.relocalisations == 1
        assert error[False] > 0.05, error  # the wrong basin is real here
        assert error[True] < 0.01, error


def test_open3d_starts_a_new_map_after_losing_track_and_joins_the_old_one_when_back():
    """Lost in a place not seen before (here: six frames without depth while the camera turns 70°), the
    odometry used to stay unknown until the camera came back to a kept keyframe. Now, after `reset_after`
    frames, it tracks on in a new map: anchored at the last pose seen (so off by the turn), but
    consistent within itself. Turning back, a kept keyframe of the first map is matched and the new map
    is re-expressed in the first one's frame. Measured: map 1 within 0.5° and 2 cm of the true motion
    relative to its first frame over its 44° of turn; after the join (22° from the first view) within
    0.2° and 1–4 mm of the truth."""
    import dataclasses

    from estimator.geometry import se3_inv
    from streamer.synth.camera import look_at
    from streamer.synth.geometry import rt

    kitchen = _Kitchen()
    part = kitchen.scene.parts[0]
    c = part.center + 1.4 * part.normal + np.array([0.0, 0.0, 0.3])
    T0 = rt(look_at(c, part.center), c)

    def turned(deg):  # about the camera's own vertical (its y axis points down)
        return T0 @ se3_exp(np.r_[0.0, np.radians(deg), 0.0, 0.0, 0.0, 0.0])

    truth = [turned(0.5 * i) for i in range(4)] + [None] * 6 + [turned(70.0 - 4.0 * i) for i in range(18)]
    frames = []
    for T in truth:
        f = kitchen.frame(T0 if T is None else T)[0]
        frames.append(dataclasses.replace(f, depth=np.zeros_like(f.depth)) if T is None else f)

    def rotation_deg(T):
        return np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1)))

    for reset_after, expect_resets in ((0, 0), (5, 1)):
        p = Open3dPoses(Open3dOdometryConfig(reset_after=reset_after))
        est = [p(f) for f in frames]
        assert p.maps.resets == expect_resets
        lost = [i for i, e in enumerate(est) if e.T_wc is None]
        if reset_after == 0:
            assert lost[:6] == list(range(4, 10)) and len(lost) > 6  # the turned view stays unknown
            continue
        assert lost == list(range(4, 10))  # the blind frames only: the first turned view starts map 1
        maps = [e.map for e in est]
        assert maps[:4] == [0] * 4 and maps[10] == 1
        ones = [i for i, m in enumerate(maps) if m == 1 and est[i].T_wc is not None]
        assert len(ones) >= 5
        a = ones[0]
        for i in ones[1:]:  # within map 1, motion relative to its first frame is right
            E = se3_inv(se3_inv(truth[a]) @ truth[i]) @ se3_inv(est[a].T_wc) @ est[i].T_wc
            assert rotation_deg(E) < 0.8 and np.linalg.norm(E[:3, 3]) < 0.03
        assert rotation_deg(se3_inv(truth[a]) @ est[a].T_wc) > 60  # its anchor is the last pose seen
        assert p.maps.joins == 1 and maps[-1] == 0
        joined = list(range(ones[-1] + 1, len(frames)))
        assert joined and all(maps[i] == 0 for i in joined)
        for i in joined:
            E = se3_inv(truth[i]) @ est[i].T_wc
            assert rotation_deg(E) < 0.3 and np.linalg.norm(E[:3, 3]) < 0.008


def test_open3d_maps_share_the_kept_keyframe_store():
    """A full store keeps its first keyframes, but a map started after losing track gets a share: the
    largest map gives up the keyframe nearest to another of its own (the newest on a tie), until both
    hold as many."""
    store = Open3dPoses(Open3dOdometryConfig(max_keyframes=4)).store

    def at(x):
        T = np.eye(4)
        T[0, 3] = x
        return T

    for x in (0.0, 0.01, 0.5, 1.0):
        store.keep(object(), at(x), 0)
    store.keep(object(), at(2.0), 0)  # full, one map: nothing changes
    assert [T[0, 3] for _, T, _ in store.kept] == [0.0, 0.01, 0.5, 1.0]
    for x in (5.0, 6.0, 7.0):
        store.keep(object(), at(x), 1)
    assert [(T[0, 3], m) for _, T, m in store.kept] == [(0.0, 0), (0.5, 0), (5.0, 1), (6.0, 1)]


def test_open3d_settings_are_the_config_keys_with_the_schema_defaults():
    """Every `odometry.open3d_*` key is a setting of `Open3dOdometryConfig`, with the same default, and
    reaches the provider that `make_pose_provider` builds; the other settings keep their defaults."""
    from streamer.config import load_config
    from streamer.poses import make_pose_provider

    assert Open3dOdometryConfig.from_config(OdometryConfig()) == Open3dOdometryConfig()
    cfg = load_config(overrides=["odometry.open3d_reset_after=2", "odometry.open3d_relocalise=false",
                                 "odometry.max_range=2.5"])
    p = make_pose_provider("open3d", None, cfg)
    assert (p.cfg.reset_after, p.cfg.relocalise, p.cfg.max_range) == (2, False, 2.5)
    assert p.cfg == Open3dOdometryConfig(reset_after=2, relocalise=False, max_range=2.5)
    assert Open3dPoses(cfg.odometry).cfg == p.cfg  # the section itself will do
