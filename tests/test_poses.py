"""Pose providers without odometry: ground truth, trajectory files (TUM, Arti4D odom CSV, DROID-SLAM CSV)
with bad input (one-line exit 2), the provider factory, and the trajectory metrics (ATE, RPE, world alignment)."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.frame import Frame
from estimator.geometry import se3_exp, se3_inv
from streamer.errors import InputError
from streamer.formats import write_tum, xyz_quat_from_pose
from streamer.poses import make_pose_provider
from streamer.poses.file import TrajectoryFilePoses
from streamer.poses.gt import GroundTruthPoses
from streamer.poses.metrics import align_poses, align_se3, ate, ate_rot, axis_to_gt, path_length, rpe, twist_to_gt
from streamer.sources.base import GroundTruth

FPS = 15.0
T0 = 1_700_000_000.0


def trajectory(n: int, seed: int = 0) -> np.ndarray:
    """A smooth handheld-like camera path: small twists integrated frame by frame."""
    rng = np.random.default_rng(seed)
    T = [se3_exp(np.r_[rng.normal(0, 0.5, 3), rng.normal(0, 1.0, 3)])]
    xi = np.r_[0.01, -0.005, 0.008, 0.01, 0.004, -0.003]
    for _ in range(n - 1):
        xi = 0.9 * xi + 0.1 * np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.01, 3)]
        T.append(T[-1] @ se3_exp(xi))
    return np.array(T)


def frame(i: int, T_wc=None) -> Frame:
    return Frame(i, T0 + i / FPS, np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32), np.eye(3), T_wc)


def stamps(n: int) -> np.ndarray:
    return T0 + np.arange(n) / FPS


def tum_lines(t: np.ndarray, T: np.ndarray) -> list[str]:
    out = []
    for ti, Ti in zip(t, T, strict=True):
        xyz, q = xyz_quat_from_pose(Ti)
        out.append(f"{ti:.9f} " + " ".join(f"{v:.9f}" for v in (*xyz, *q)))
    return out


# --- ground truth ----------------------------------------------------------------------------------

class _Source:
    def __init__(self, T):
        self.gt = GroundTruth(T_wc=T)
        self.timestamps = stamps(len(T))
        self.name = "fake"


def test_gt_provider_reads_the_table_and_reports_nan_rows():
    T = trajectory(5)
    T[2] = np.nan
    p = GroundTruthPoses(_Source(T))
    np.testing.assert_array_equal(p(frame(1)).T_wc, T[1])
    est = p(frame(2))
    assert est.T_wc is None and "NaN" in est.reason
    assert p(frame(9)).T_wc is None  # outside the table


def test_gt_provider_falls_back_to_the_frame_pose():
    T = trajectory(2)
    p = GroundTruthPoses(None)
    np.testing.assert_array_equal(p(frame(0, T[1])).T_wc, T[1])
    assert p(frame(0)).T_wc is None


def test_factory_gt_without_ground_truth_is_an_input_error():
    src = _Source(trajectory(3))
    src.gt = GroundTruth(T_wc=None)
    with pytest.raises(InputError, match="no ground-truth poses"):
        make_pose_provider("gt", src)


def test_factory_unknown_spec_is_an_input_error():
    with pytest.raises(InputError, match="expected one of gt, droid, kiss-icp, open3d"):
        make_pose_provider("orb-slam", _Source(trajectory(3)))


def test_droid_needs_the_sequences_trajectory(tmp_path):
    src = _Source(trajectory(3))
    src.path = tmp_path
    with pytest.raises(InputError, match=r"cam_trajectory.csv.*--poses droid needs"):
        make_pose_provider("droid", src)


def test_factory_builds_each_method(tmp_path):
    src = _Source(trajectory(6))
    path = tmp_path / "traj.txt"
    write_tum(path, src.timestamps, src.gt.T_wc)
    assert isinstance(make_pose_provider("gt", src), GroundTruthPoses)
    assert make_pose_provider("kiss-icp", src).name == "kiss-icp"
    assert make_pose_provider("open3d", src).name == "open3d"
    assert isinstance(make_pose_provider(str(path), src), TrajectoryFilePoses)
    with pytest.raises(InputError, match="not found"):
        make_pose_provider(str(tmp_path / "missing.txt"), src)


def test_open3d_options_come_from_the_config():
    from streamer.config import load_config

    default = make_pose_provider("open3d", None, load_config())
    assert default.cfg.moving_threshold == 0.02 and default.cfg.relocalise and default.cfg.reset_after == 5
    cfg = load_config([], ["odometry.open3d_moving_threshold=0", "odometry.open3d_relocalise=false",
                           "odometry.open3d_reset_after=0"])
    p = make_pose_provider("open3d", None, cfg)
    assert p.cfg.moving_threshold == 0.0 and not p.cfg.relocalise and p.cfg.reset_after == 0


# --- trajectory files ------------------------------------------------------------------------------

def test_a_tum_file_with_maps_gives_each_frame_its_map(tmp_path):
    T = trajectory(20)
    maps = np.repeat([0, 2, 0], [8, 7, 5])  # restarted at frame 8, joined back at frame 15
    path = tmp_path / "t.txt"
    write_tum(path, stamps(20), T, maps)
    p = TrajectoryFilePoses(path, stamps(20))
    assert [p(frame(i)).map for i in range(20)] == maps.tolist()


def test_tum_file_gives_each_frame_its_pose(tmp_path):
    T = trajectory(20)
    path = tmp_path / "t.txt"
    write_tum(path, stamps(20), T)
    p = TrajectoryFilePoses(path, stamps(20))
    for i in (0, 7, 19):
        np.testing.assert_allclose(p(frame(i)).T_wc, T[i], atol=1e-6)
    assert p.unknown == 0


def test_nearest_association_tolerates_a_faster_jittery_tracker(tmp_path):
    rng = np.random.default_rng(1)
    t_file = T0 + np.arange(60) / 30.0 + rng.uniform(-0.004, 0.004, 60)  # 30 Hz with 4 ms jitter
    T = trajectory(60)
    path = tmp_path / "t.txt"
    path.write_text("\n".join(tum_lines(t_file, T)) + "\n")
    p = TrajectoryFilePoses(path, stamps(29))
    assert p.unknown == 0
    i = 10
    j = int(np.argmin(np.abs(t_file - stamps(29)[i])))
    np.testing.assert_allclose(p(frame(i)).T_wc, T[j], atol=1e-6)


def test_gap_leaves_frames_unknown_with_a_reason(tmp_path, caplog):
    T = trajectory(30)
    keep = np.r_[0:10, 16:30]  # rows 10..15 missing
    path = tmp_path / "gap.txt"
    write_tum(path, stamps(30)[keep], T[keep])
    with caplog.at_level(logging.WARNING):
        p = TrajectoryFilePoses(path, stamps(30))
    assert "gaps" in caplog.text
    unknown = [i for i in range(30) if p(frame(i)).T_wc is None]
    assert unknown == list(range(10, 16))
    assert "no pose within" in p(frame(12)).reason
    np.testing.assert_allclose(p(frame(16)).T_wc, T[16], atol=1e-6)


def test_nan_row_makes_that_frame_unknown_not_a_neighbours_pose(tmp_path, caplog):
    T = trajectory(12)
    lines = tum_lines(stamps(12), T)
    lines[5] = f"{stamps(12)[5]:.9f} nan 0 0 0 0 0 1"
    path = tmp_path / "nan.txt"
    path.write_text("\n".join(lines) + "\n")
    with caplog.at_level(logging.WARNING):
        p = TrajectoryFilePoses(path, stamps(12))
    assert "non-finite" in caplog.text
    assert p(frame(5)).T_wc is None
    assert p(frame(4)).T_wc is not None and p(frame(6)).T_wc is not None


def test_duplicate_timestamps_warn_and_keep_the_first(tmp_path, caplog):
    T = trajectory(10)
    lines = tum_lines(stamps(10), T)
    other = tum_lines(stamps(10)[3:4], trajectory(1, seed=9))[0]
    lines.insert(4, other)  # a second pose at frame 3's time
    path = tmp_path / "dup.txt"
    path.write_text("\n".join(lines) + "\n")
    with caplog.at_level(logging.WARNING):
        p = TrajectoryFilePoses(path, stamps(10))
    assert "duplicate" in caplog.text
    np.testing.assert_allclose(p(frame(3)).T_wc, T[3], atol=1e-6)
    assert p.unknown == 0


def test_non_monotonic_timestamps_warn_and_are_sorted(tmp_path, caplog):
    T = trajectory(10)
    lines = tum_lines(stamps(10), T)
    lines[2], lines[6] = lines[6], lines[2]
    path = tmp_path / "order.txt"
    path.write_text("\n".join(lines) + "\n")
    with caplog.at_level(logging.WARNING):
        p = TrajectoryFilePoses(path, stamps(10))
    assert "not monotonic" in caplog.text
    for i in range(10):
        np.testing.assert_allclose(p(frame(i)).T_wc, T[i], atol=1e-6)


def test_times_that_do_not_overlap_the_sequence_stop_with_input_error(tmp_path):
    path = tmp_path / "ns.txt"
    write_tum(path, stamps(10) + 3600.0, trajectory(10))  # another recording
    with pytest.raises(InputError, match="no pose within .* of any frame"):
        TrajectoryFilePoses(path, stamps(10))


def test_malformed_and_missing_files_stop_with_input_error(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text(f"{T0} 1 2 3 0 0 0 1\n{T0 + 0.1} one 2 3 0 0 0 1\n")
    with pytest.raises(InputError, match=r"bad.txt:2"):
        TrajectoryFilePoses(bad, stamps(2))
    with pytest.raises(InputError, match="not found"):
        TrajectoryFilePoses(tmp_path / "none.txt", stamps(2))
    allnan = tmp_path / "allnan.txt"
    allnan.write_text(f"{T0} nan 2 3 0 0 0 1\n")
    with pytest.raises(InputError, match="no valid pose"):
        TrajectoryFilePoses(allnan, stamps(2))


def test_arti4d_odom_csv_is_composed_with_the_calibration(tmp_path):
    world_T_base = trajectory(8)
    base_T_cam = se3_exp(np.r_[0.1, -0.2, 3.0, 0.05, 0.0, 0.1])
    path = tmp_path / "seq.csv"
    rows = ["timestamp,x,y,z,qx,qy,qz,qw"]
    for t, T in zip(stamps(8), world_T_base, strict=True):
        xyz, q = xyz_quat_from_pose(T)
        rows.append(f"{int(round(t * 1e9))}," + ",".join(f"{v:.9f}" for v in (*xyz, *q)))
    path.write_text("\n".join(rows) + "\n")
    p = TrajectoryFilePoses(path, stamps(8), base_T_cam=base_T_cam)
    assert p.kind == "odom"
    np.testing.assert_allclose(p(frame(4)).T_wc, world_T_base[4] @ base_T_cam, atol=1e-6)


def test_droid_csv_reads_scalar_first_quaternions_and_applies_the_registration(tmp_path):
    T_map = trajectory(6)
    reg = se3_exp(np.r_[0.0, 0.0, 0.7, 1.0, -2.0, 0.5])
    rows = ["timestamp,x,y,z,qx,qy,qz,qw"]  # the header DROID writes; the values are w, x, y, z
    for t, T in zip(stamps(6), T_map, strict=True):
        xyz, (x, y, z, w) = xyz_quat_from_pose(T)
        rows.append(f"{t:.9f}," + ",".join(f"{v:.9f}" for v in (*xyz, w, x, y, z)))
    (tmp_path / "cam_trajectory.csv").write_text("\n".join(rows) + "\n")
    reg_json = json.dumps({"transformation_matrix": reg.ravel().tolist()})
    (tmp_path / "registration_matrix.json").write_text(reg_json)
    p = TrajectoryFilePoses(tmp_path / "cam_trajectory.csv", stamps(6))
    assert p.kind == "droid"
    np.testing.assert_allclose(p(frame(3)).T_wc, reg @ T_map[3], atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.lists(st.integers(1, 38), max_size=8, unique=True))
def test_property_file_poses_are_exact_or_unknown(tmp_path_factory, seed, missing):
    """Any subset of rows deleted: each frame gets exactly its own pose, or is unknown exactly when its
    row is missing (one missing row at the file's rate already exceeds the tolerance)."""
    n = 40
    T = trajectory(n, seed)
    keep = np.setdiff1d(np.arange(n), missing)
    path = tmp_path_factory.mktemp("prop") / "t.txt"
    write_tum(path, stamps(n)[keep], T[keep])
    p = TrajectoryFilePoses(path, stamps(n))
    for i in range(n):
        est = p(frame(i))
        if i in missing:
            assert est.T_wc is None
        else:
            np.testing.assert_allclose(est.T_wc, T[i], atol=1e-5)


# --- metrics ---------------------------------------------------------------------------------------

def test_ate_is_zero_for_a_rigidly_moved_trajectory_and_recovers_the_motion():
    T_gt = trajectory(50)
    M = se3_exp(np.r_[0.3, -0.2, 1.1, 2.0, -1.0, 0.5])  # est world → gt world
    T_est = se3_inv(M) @ T_gt
    a = ate(T_est, T_gt)
    assert a.rmse < 1e-9 and a.frames == 50
    np.testing.assert_allclose(a.T_gt_est, M, atol=1e-9)
    assert ate(T_est, T_gt, align=False).rmse > 0.5


def test_ate_known_answer_and_percent_of_path():
    T_gt = np.tile(np.eye(4), (4, 1, 1))
    T_gt[:, 0, 3] = [0.0, 1.0, 1.0, 0.0]  # the corners of a 1 m square
    T_gt[:, 1, 3] = [0.0, 0.0, 1.0, 1.0]
    T_est = T_gt.copy()
    # ±10 cm out of plane in a saddle pattern: orthogonal to every tilt and shift, so the best
    # alignment is the identity and the RMSE is exactly 10 cm.
    T_est[:, 2, 3] = [0.1, -0.1, 0.1, -0.1]
    a = ate(T_est, T_gt)
    assert a.rmse == pytest.approx(0.1, abs=1e-9)
    assert a.path_length == pytest.approx(3.0)
    assert a.percent == pytest.approx(100 * 0.1 / 3.0)


def test_ate_and_rpe_skip_unknown_frames():
    T_gt = trajectory(20)
    T_est = T_gt.copy()
    T_est[[3, 4, 11]] = np.nan
    assert ate(T_est, T_gt).frames == 17
    r = rpe(T_est, T_gt)
    assert r.pairs == 19 - 5 and r.trans_rmse < 1e-9


def test_rpe_known_answer_and_world_invariance():
    T_gt = trajectory(30)
    step = se3_exp(np.r_[0, 0, np.radians(1.0), 0.002, 0, 0])  # 1° and 2 mm extra each frame
    T_est = [T_gt[0]]
    for i in range(1, 30):
        T_est.append(T_est[-1] @ se3_inv(T_gt[i - 1]) @ T_gt[i] @ step)
    T_est = np.array(T_est)
    r = rpe(T_est, T_gt)
    assert r.rot_rmse_deg == pytest.approx(1.0, abs=1e-6)
    assert r.trans_rmse == pytest.approx(0.002, abs=1e-6)
    M = se3_exp(np.r_[1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert rpe(M @ T_est, T_gt).trans_rmse == pytest.approx(r.trans_rmse, abs=1e-9)


def test_align_falls_back_to_orientations_on_a_straight_path():
    T_gt = np.tile(np.eye(4), (10, 1, 1))
    T_gt[:, 0, 3] = np.linspace(0, 1, 10)  # collinear centres: rotation about x unobservable from them
    M = se3_exp(np.r_[0.4, 0.0, 0.0, 0.0, 1.0, 0.0])
    np.testing.assert_allclose(align_se3(se3_inv(M) @ T_gt, T_gt), M, atol=1e-9)


def test_full_pose_alignment_known_answer():
    T_gt = trajectory(40, seed=3)
    M = se3_exp(np.r_[0.3, -0.2, 0.5, 1.0, -2.0, 0.5])
    T_est = se3_inv(M) @ T_gt
    T_est[5] = np.nan  # unknown frames are left out
    np.testing.assert_allclose(align_poses(T_est, T_gt), M, atol=1e-9)
    r = ate_rot(T_est, T_gt)
    assert r.frames == 39 and r.max_deg < 1e-5
    # One frame's orientation off by 2° about its own z, the rest exact: the mean barely moves, and that
    # frame's error is the 2° it was given.
    T_est2 = T_est.copy()
    T_est2[10] = T_est2[10] @ se3_exp(np.r_[0.0, 0.0, np.radians(2.0), 0.0, 0.0, 0.0])
    r = ate_rot(T_est2, T_gt)
    assert r.max_deg == pytest.approx(2.0, abs=0.1) and r.median_deg < 0.1


def test_full_pose_alignment_is_well_conditioned_where_positions_are_not():
    # A nearly straight 1 m path (3 mm sideways wobble), 1 cm of position noise, exact orientations:
    # positions pin the rotation about the path's line only through the wobble, so Umeyama's rotation is
    # degrees off; the frames' orientations give it exactly.
    rng = np.random.default_rng(1)
    n = 60
    T_gt = np.array([se3_exp(np.r_[0.1 * np.sin(i / 9), 0.2, 0.0, 0.0, 0.0, 0.0]) for i in range(n)])
    T_gt[:, 0, 3] = np.linspace(0.0, 1.0, n)
    T_gt[:, 1, 3] = 0.003 * np.sin(np.linspace(0, 6, n))
    M = se3_exp(np.r_[0.1, 0.3, -0.2, 0.5, 0.2, -0.1])
    T_est = se3_inv(M) @ T_gt
    T_est[:, :3, 3] += rng.normal(scale=0.01, size=(n, 3))

    def angle(A):
        # ‖R₁ − R₂‖_F = 2√2·sin(θ/2): exact near 0, where arccos of the trace loses half the digits
        # (its floor is ~1e-6° in float64, which this assertion sits at).
        return np.degrees(2 * np.arcsin(min(1.0, np.linalg.norm(A[:3, :3] - M[:3, :3]) / (2 * np.sqrt(2)))))

    assert angle(align_poses(T_est, T_gt)) < 1e-6
    assert np.linalg.norm(align_poses(T_est, T_gt)[:3, 3] - M[:3, 3]) < 0.01
    assert angle(align_se3(T_est, T_gt)) > 3.0


def test_axis_and_twist_to_gt_follow_the_alignment():
    M = se3_exp(np.r_[0.2, 0.5, -0.3, 1.0, 0.0, 2.0])
    axis, origin = np.array([0.0, 0.0, 1.0]), np.array([1.0, 2.0, 0.0])
    a, o = axis_to_gt(M, axis, origin)
    np.testing.assert_allclose(a, M[:3, :3] @ axis)
    np.testing.assert_allclose(o, M[:3, :3] @ origin + M[:3, 3])
    xi = np.r_[axis, -np.cross(axis, origin)]  # revolute about the line (origin, axis)
    for theta in (0.3, 1.2):
        np.testing.assert_allclose(se3_exp(twist_to_gt(M, xi) * theta), M @ se3_exp(xi * theta) @ se3_inv(M),
                                   atol=1e-9)


def test_path_length():
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, 3] = [[0, 0, 0], [3, 4, 0], [3, 4, 1]]
    assert path_length(T) == pytest.approx(6.0)


def test_an_exclusion_computes_its_masks_once_and_only_when_read():
    from streamer.poses.base import NO_EXCLUSION, Exclusion

    calls = []
    mask, core = np.ones((2, 3), bool), np.zeros((2, 3), bool)
    lazy = Exclusion.lazy(lambda: calls.append(1) or (mask, core))
    assert calls == []
    assert lazy.mask is mask and lazy.core is core and lazy.mask is mask and calls == [1]
    assert Exclusion.lazy(lambda: None).mask is None  # nothing to exclude yet
    assert Exclusion(mask).core is None and NO_EXCLUSION.mask is None
    p = GroundTruthPoses()  # a provider that ignores the pixels never reads them
    p(frame(0, np.eye(4)), Exclusion.lazy(lambda: calls.append(2)))
    assert calls == [1]
