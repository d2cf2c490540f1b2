"""The Open3D aligner alone (`streamer.poses.open3d.alignment`): a known relative pose recovered between
two rendered views, at full and half resolution; a target's pyramid gradients built once and reused;
the relative gain's known answer; and a pyramid whose coarsest level holds too little depth."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.geometry import se3_exp, se3_inv, so3_log
from streamer.poses.open3d.alignment import MIN_CORRESPONDENCES, Aligner
from streamer.poses.open3d.config import Open3dOdometryConfig

pytest.importorskip("open3d")


def _views(size=(640, 480), step=np.r_[0.01, -0.02, 0.005, 0.012, -0.008, 0.006]):
    """Two views of the generator's kitchen (seed 3) from 1.4 m in front of its first part, the second
    moved by the twist `step` (ω rad, v m) in the first camera's frame: (aligner, first, second,
    T_first_second)."""
    from estimator.frame import Frame
    from streamer.synth.camera import intrinsics, look_at
    from streamer.synth.geometry import rt
    from streamer.synth.render import Renderer
    from streamer.synth.scene import build_scene

    scene = build_scene("kitchen", 3, hard=False)
    K = intrinsics(*size)
    renderer = Renderer(scene, K, size)
    part = scene.parts[0]
    c = part.center + 1.4 * part.normal + np.array([0.0, 0.0, 0.3])
    T_w_a = rt(look_at(c, part.center), c)
    T_a_b = se3_exp(step)
    frames = []
    for i, T in enumerate((T_w_a, T_w_a @ T_a_b)):
        r = renderer.render(T, np.zeros(len(scene.parts)), None)
        z = np.where(np.isfinite(r.z), r.z, 0.0).astype(np.float32)
        rgb = (np.clip(r.color, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8)
        frames.append(Frame(index=i, timestamp=i / 15, rgb=rgb, depth=z, K=K))
    aligner = Aligner(Open3dOdometryConfig())
    a, b = (aligner.view(f, None) for f in frames)
    return aligner, a, b, T_a_b


def _error(T, T_true):
    E = se3_inv(T_true) @ T
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(np.linalg.norm(so3_log(E[:3, :3]))))


@pytest.fixture(scope="module")
def vga():
    return _views()


@pytest.mark.parametrize("step, coarse, bound", [
    (None, False, (0.002, 0.1)),
    (None, True, (0.01, 0.5)),
    (np.r_[0.0, 0.0, 0.0, 0.005, 0.0, 0.0], True, (0.002, 0.2)),
])
def test_a_known_relative_pose_is_recovered(vga, step, coarse, bound):
    """Started from rest, at the view's resolution (320×240 from 640×480) and on the tracking levels
    below it (160×120). 2.4 cm and 1.4° between the views: within 2 mm and 0.1° at full resolution,
    within a coarse pixel (about 9 mm here) on the tracking levels; a frame's 5 mm step within 2 mm there.
    Measured: 1.1 mm / 0.06°, 6.5 mm / 0.32°, 0.6 mm / 0.15° (Open3D's legacy odometry, which this
    replaced: 1.0 mm / 0.05°, 6.8 mm / 0.35°, 1.0 mm / 0.10°)."""
    aligner, a, b, T_a_b = vga if step is None else _views(step=step)
    assert aligner.coarse
    T, fitness = aligner.align(b, a, np.eye(4), coarse=coarse)
    t, r = _error(T, T_a_b)
    assert t < bound[0] and r < bound[1], (t, r)
    assert 0.8 < fitness <= 1.0
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)  # a rotation, not float32's near one


def test_a_targets_gradients_are_built_once(vga):
    """A keyframe is the target of every frame until the next one: its gradients are kept on the view."""
    aligner, a, b, _ = vga
    aligner.align(b, a, np.eye(4))
    kept = [level.gradients for level in a.levels]
    assert all(g is not None for g in kept)
    aligner.align(b, a, np.eye(4))
    assert all(level.gradients is g for level, g in zip(a.levels, kept, strict=True))
    assert all(level.gradients is None for level in b.levels)  # a source never needs them


def test_relative_gain_known_answer(vga):
    """A source twice as bright as the target over their correspondences is scaled by a half."""
    aligner, a, _, _ = vga
    brighter = aligner.view_of(a.gray, a.depth)
    for level in brighter.levels:
        level.intensity *= 2.0
    assert aligner._relative_gain(brighter.levels[0], a.levels[0], np.eye(4)) == pytest.approx(0.5, rel=1e-5)


def test_a_coarsest_level_without_enough_depth_is_skipped(monkeypatch):
    """At 320×240 the coarsest level is 20×15. A target keeping depth in only a corner of the view has 12
    valid pixels there, fewer than a step needs: that level is skipped and the finer ones align (a corner
    constrains the pose weakly: measured 1.3 cm, 0.5°). Stepping on it instead loses the alignment."""
    import streamer.poses.open3d.alignment as alignment

    aligner, a, b, T_a_b = _views(size=(320, 240), step=np.r_[0.0, 0.01, 0.0, 0.01, 0.0, 0.0])
    depth = a.depth.copy()
    depth[:, : 3 * depth.shape[1] // 4] = 0.0
    depth[depth.shape[0] // 4 :, :] = 0.0
    corner = aligner.view_of(a.gray, depth)
    assert corner.levels[-1].n < MIN_CORRESPONDENCES <= corner.levels[0].n
    T, fitness = aligner.align(b, corner, np.eye(4))
    t, r = _error(T, T_a_b)
    assert fitness > 0.5 and t < 0.02 and r < 1.0, (fitness, t, r)
    monkeypatch.setattr(alignment, "MIN_CORRESPONDENCES", 1)
    assert aligner.align(b, corner, np.eye(4))[1] == 0.0


def test_one_thread_gives_the_same_alignment_every_time(vga, monkeypatch):
    """Open3D sizes its kernels' thread pool from the machine; with OMP_NUM_THREADS=1 the aligner limits it
    to one thread, whose sums run in a fixed order: repeated alignments agree bit for bit (with two
    threads they differ by about 1e-7)."""
    import open3d as o3d

    before = o3d.utility.get_max_threads()
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    try:
        aligner = Aligner(Open3dOdometryConfig())
        assert o3d.utility.get_max_threads() == 1
        _, a, b, _ = vga
        first = aligner.align(b, a, np.eye(4), coarse=True)[0]
        assert all(np.array_equal(aligner.align(b, a, np.eye(4), coarse=True)[0], first) for _ in range(4))
    finally:
        o3d.utility.set_max_threads(before)
