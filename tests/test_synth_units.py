"""Unit tests of the synthetic generator's parts: joint motion = exp(ξθ), renderer depth and pixel
convention, sensor noise model, interaction schedule rules, determinism, the command line."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from streamer.synth.camera import intrinsics, trajectory
from streamer.synth.furniture import joint_transform
from streamer.synth.geometry import rot_axis
from streamer.synth.hand import hand_track
from streamer.synth.render import Renderer
from streamer.synth.scene import STYLES, build_scene
from streamer.synth.script import make_script
from streamer.synth.sensor import Sensor, SensorParams, depth_sigma


def _hat(xi):
    w, v = xi[:3], xi[3:]
    M = np.zeros((4, 4))
    M[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    M[:3, 3] = v
    return M


unit = st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda a: np.linalg.norm(a) > 0.1)
point = st.lists(st.floats(-3, 3), min_size=3, max_size=3)


@settings(max_examples=40, deadline=None)
@given(axis=unit, origin=point, theta=st.floats(-2.0, 2.0), revolute=st.booleans())
def test_joint_transform_is_the_exponential_of_the_twist(axis, origin, theta, revolute):
    a = np.asarray(axis) / np.linalg.norm(axis)
    p = np.asarray(origin)
    xi = np.concatenate([a, -np.cross(a, p)]) if revolute else np.concatenate([np.zeros(3), a])
    T = joint_transform("revolute" if revolute else "prismatic", p, a, theta)
    assert np.allclose(T, expm(_hat(xi) * theta), atol=1e-9)
    if revolute:  # points on the axis do not move
        q = p + 0.7 * a
        assert np.allclose(T[:3, :3] @ q + T[:3, 3], q)


def test_scene_parts_twist_matches_their_motion():
    scene = build_scene("kitchen", 0)
    for part in scene.parts:
        th = 0.3 if part.type == "revolute" else 0.2
        assert np.allclose(part.T(th), expm(_hat(part.twist()) * th), atol=1e-9)
        # opening moves the handle towards the person (out of the furniture), never into it
        T = part.T(th)
        h = T[:3, :3] @ part.handle + T[:3, 3]
        if not part.name.startswith("sliding"):
            assert (h - part.handle) @ part.normal > 0.01, part.name


def test_renderer_depth_is_z_depth_with_opencv_pixel_centres():
    """A camera 1.0 m above the room's free centre, looking down, tilted 12° about its x axis: the
    z-depth of every pixel from the plane-ray intersection with pixel centres at integer coordinates
    (OpenCV), checked exactly."""
    scene = build_scene("office", 1)
    W, H = 64, 48
    K = intrinsics(W, H)
    r = Renderer(scene, K, (W, H))
    c = np.array([scene.room[0] / 2, scene.room[1] / 2, 1.0])
    R = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]) @ rot_axis([1, 0, 0], np.deg2rad(12))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, c
    out = r.render(T, np.zeros(len(scene.parts)), None)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    d_w = d_c @ R.T
    expected = c[2] / -d_w[..., 2]  # t along d_c (unit z) = z-depth
    assert np.all(out.owner == -1)
    assert np.allclose(out.z, expected, rtol=1e-5, atol=1e-5)
    # half a pixel off would show: the depth changes by more than that across a row
    assert np.abs(np.diff(expected, axis=0)).min() > 1e-3


def test_sensor_depth_noise_quantisation_and_dropouts():
    rng = np.random.default_rng(0)
    W, H = 200, 150
    p = SensorParams(edge_drop=1.0, random_drop=0.0, grazing_cos=0.1)
    s = Sensor(p, np.array([0.0, 0.75]), (W, H), 15, rng)
    for z0 in (0.6, 1.5, 3.0):
        z = np.full((H, W), z0, np.float32)
        mm = s.depth_mm(z, np.zeros((H, W), np.int16), np.ones((H, W), np.float32))
        assert mm.dtype == np.uint16 and np.all(mm > 0)
        err = mm / 1000.0 - z0
        # σ(z) = 1.2 mm + 1.9 mm (z - 0.4)², plus the mm rounding (1/√12 mm)
        expected = np.sqrt(depth_sigma(z0) ** 2 + (0.001**2) / 12)
        assert abs(err.std() - expected) < 0.1 * expected
        assert abs(err.mean()) < 0.2e-3
    # range limits
    z = np.full((H, W), 5.0, np.float32)
    assert not s.depth_mm(z, np.zeros((H, W), np.int16), np.ones((H, W), np.float32)).any()
    # a dark material loses about its dropout fraction of pixels
    z = np.full((H, W), 1.0, np.float32)
    mm = s.depth_mm(z, np.ones((H, W), np.int16), np.ones((H, W), np.float32))
    assert 0.55 < np.mean(mm == 0) < 0.95
    # a depth step: the far side of the discontinuity has no depth, flat regions keep theirs
    z = np.full((H, W), 1.0, np.float32)
    z[:, W // 2 :] = 2.0
    mm = s.depth_mm(z, np.zeros((H, W), np.int16), np.ones((H, W), np.float32))
    assert np.all(mm[:, W // 2] == 0) and np.all(mm[:, W // 2 - 2] > 0) and np.all(mm[:, W // 2 + 2] > 0)
    # grazing incidence
    mm = s.depth_mm(
        np.full((H, W), 1.0, np.float32), np.zeros((H, W), np.int16), np.full((H, W), 0.05, np.float32)
    )
    assert not mm.any()


@pytest.mark.parametrize("style", STYLES)
def test_schedule_rules_easy(style):
    """600 frames at 15 Hz: 3-8 interactions of 30-90 frames, doors 30-100°, drawers 0.15-0.45 m, the
    hand absent between interactions, each object once."""
    scene = build_scene(style, 5)
    rng = np.random.default_rng(5)
    script = make_script(scene, "easy", 600, 15, rng)
    acts = script.interactions
    assert 3 <= len(acts) <= 8
    assert len({a.part for a in acts}) == len(acts)
    types = {scene.parts[a.part].type for a in acts}
    assert types == {"revolute", "prismatic"}
    for a in acts:
        assert 30 <= a.end - a.start + 1 <= 90
        th = script.theta[a.start : a.end + 1, a.part]
        part = scene.parts[a.part]
        travel = th.max() - th.min()
        if part.name.startswith("door"):
            assert np.deg2rad(30) - 1e-9 <= travel <= np.deg2rad(100) + 1e-9
        elif part.name.startswith("drawer"):
            assert 0.15 - 1e-9 <= travel <= 0.45 + 1e-9
        assert travel > 0
    T = trajectory(scene, script, rng)
    hands = hand_track(scene, script, T)
    inside = np.zeros(600, bool)
    for a in acts:
        inside[a.start : a.end + 1] = True
    assert all((h is None) == (not inside[i]) for i, h in enumerate(hands))
    # parts move only during their interactions
    moving = np.abs(np.diff(script.theta, axis=0)).sum(1) > 0
    assert not np.any(moving & ~inside[1:])


def test_schedule_hard_has_repeats_and_hands_left_in_view():
    repeats = not_retracted = 0
    for seed in range(4):
        scene = build_scene("lab", seed, hard=True)
        script = make_script(scene, "hard", 600, 15, np.random.default_rng(seed))
        parts = [a.part for a in script.interactions]
        repeats += len(parts) - len(set(parts))
        not_retracted += sum(not a.retract for a in script.interactions[:-1])
        assert 3 <= len(parts) <= 8
    assert repeats > 0 and not_retracted > 0
    kinds = {p.kind for s in range(4) for p in build_scene("kitchen", s, hard=True).parts}
    assert kinds & {"dark", "metal", "glass"}


def _read_all(d):
    import cv2

    out = {}
    for p in sorted(d.rglob("*")):
        if p.is_file():
            rel = str(p.relative_to(d))
            out[rel] = (
                cv2.imread(str(p), cv2.IMREAD_UNCHANGED) if p.suffix in (".png", ".jpg") else p.read_bytes()
            )
    return out


def test_generation_is_deterministic_per_seed(tmp_path):
    from streamer.synth import generate

    a = generate(
        tmp_path / "a" / "seq",
        scene="storage",
        preset="hard",
        seed=4,
        frames=70,
        size=(64, 48),
        progress=False,
    )
    b = generate(
        tmp_path / "b" / "seq",
        scene="storage",
        preset="hard",
        seed=4,
        frames=70,
        size=(64, 48),
        progress=False,
    )
    c = generate(
        tmp_path / "c" / "seq",
        scene="storage",
        preset="hard",
        seed=5,
        frames=70,
        size=(64, 48),
        progress=False,
    )
    fa, fb, fc = _read_all(a), _read_all(b), _read_all(c)
    assert (
        any(not np.array_equal(fa[k], fc[k]) for k in fa if k.startswith("depth/") and k in fc)
        or fa.keys() != fc.keys()
    )
    assert fa.keys() == fb.keys() and len(fa) > 4 * 70
    for k in fa:
        assert np.array_equal(fa[k], fb[k]) if isinstance(fa[k], np.ndarray) else fa[k] == fb[k], k
    assert (a / "odom" / "seq.csv").read_bytes() != (c / "odom" / "seq.csv").read_bytes()


def test_cli_writes_a_sequence_and_rejects_bad_input(tmp_path, capsys):
    from streamer.cli import main

    out = tmp_path / "lab_q"
    assert (
        main(
            [
                "synth",
                str(out),
                "--scene",
                "lab",
                "--frames",
                "20",
                "--size",
                "48x36",
                "--quiet",
                "--preview",
                str(tmp_path / "img"),
            ]
        )
        == 0
    )
    assert len(list((out / "rgb").glob("lab_q_*.jpg"))) == 20 and (out / "odom" / "lab_q.csv").is_file()
    assert sorted(p.name for p in (tmp_path / "img").iterdir()) == [
        "synth_depth.png",
        "synth_hand_mask.png",
        "synth_rgb.png",
    ]
    for bad in (["--size", "640"], ["--scene", "garage"], ["--preset", "medium"], ["--frames", "1"]):
        with pytest.raises(SystemExit) as e:
            main(["synth", str(tmp_path / "x"), *bad])
        assert e.value.code == 2
    assert main(["synth", str(tmp_path / "y"), "--fps", "0.5", "--frames", "5", "--size", "48x36"]) == 2
    # never deletes a directory it did not write
    keep = tmp_path / "mine"
    keep.mkdir()
    (keep / "notes.txt").write_text("precious")
    assert main(["synth", str(keep), "--frames", "5", "--size", "48x36", "--quiet"]) == 2
    assert (keep / "notes.txt").read_text() == "precious"
    # but overwrites its own output
    assert main(["synth", str(out), "--frames", "5", "--size", "48x36", "--quiet"]) == 0
    assert len(list((out / "rgb").glob("*.jpg"))) == 5


def _strong_corners(img) -> int:
    """Local maxima of the Shi-Tomasi response (min eigenvalue) above an absolute threshold, with the
    texture seen at about the scale it has in a 640x480 frame (a 0.4 m front at 1 m: ~130 px)."""
    import cv2

    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255
    g = cv2.resize(g, (128, 128), interpolation=cv2.INTER_AREA)
    e = cv2.cornerMinEigenVal(g, 5, 3)
    return int(np.sum((e == cv2.dilate(e, np.ones((7, 7)))) & (e > 5e-4)))


def test_textures_give_shi_tomasi_corners_and_flat_ones_do_not():
    from streamer.synth import textures as tx

    rng = np.random.default_rng(1)
    textured = {
        "wood": tx.wood(rng),
        "paint + label": tx.printed_label(rng, tx.noise_paint(rng, (200, 200, 190)), n=1),
        "tiles": tx.tiles(rng),
        "bricks": tx.bricks(rng),
        "poster": tx.poster(rng),
        "metal + label": tx.printed_label(rng, tx.brushed_metal(rng), n=1),
    }
    for name, img in textured.items():
        assert _strong_corners(img) >= 15, name
    assert _strong_corners(tx.flat(rng, (200, 200, 200))) <= 2


def test_benchmark_runs(capsys):
    from streamer.bench.synth import main

    main(["--frames", "6", "--size", "64x48"])
    out = capsys.readouterr().out
    assert "frames/s" in out and "ray casts" in out


def test_long_sequences_keep_interacting():
    """A 3000-frame sequence (memory benchmark) keeps the pace of a 600-frame one."""
    scene = build_scene("storage", 2)
    script = make_script(scene, "easy", 3000, 15, np.random.default_rng(2))
    acts = script.interactions
    assert len(acts) >= 20 and acts[-1].end > 2500
    assert all(30 <= a.end - a.start + 1 <= 90 for a in acts)
    assert all(b.start > a.end for a, b in zip(acts, acts[1:], strict=False))


def test_depth_normals_of_a_tilted_plane():
    """A plane n·p = 1 rendered to a depth image gives back n (towards the camera) at every pixel,
    NaN next to a hole; rotating a static pixel's normal into another camera is the relative rotation."""
    from estimator.geometry import make_T, so3_exp
    from streamer.synth.truth import SynthTruth, depth_normals, move_normals

    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    n = np.array([0.3, -0.2, -1.0])
    n /= np.linalg.norm(n)
    vv, uu = np.mgrid[0:120, 0:160].astype(float)
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    depth = (-1.0 / (rays @ n)).astype(np.float32)  # n·(z·ray) = −1: the plane in front of the camera
    depth[60, 100] = 0
    uv = np.array([[40, 30], [80, 60], [120, 90], [100, 63]])  # the last one 3 px below the hole
    out = depth_normals(depth, uv, K)
    assert np.allclose(out[:3], n, atol=1e-3)
    assert np.isnan(out[3]).all()
    T_wc = np.stack([np.eye(4), make_T(so3_exp(np.array([0.0, 0.4, 0.0])), np.array([0.1, 0, 0]))])
    truth = SynthTruth(lambda i: None, np.zeros((2, 0)), [])
    moved = move_normals(out[:1], np.zeros(1, int), 0, 1, T_wc, {}, truth)
    assert np.allclose(moved[0], T_wc[1][:3, :3].T @ n, atol=1e-3)
