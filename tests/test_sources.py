"""Arti4D raw and TUM RGB-D readers on fixtures written in their exact layouts."""

import logging
import shutil

import numpy as np
import pytest
from conftest import MARKER_W, RZ180, physical_camera_pose, write_arti4d

from streamer.errors import FrameError, InputError
from streamer.sources import open_source
from streamer.sources.arti4d import Arti4DSequence
from streamer.sources.tum import TumSequence


@pytest.mark.parametrize("flipped", [True, False])
def test_calibration_and_flip_map_one_world_point_to_one_place(tmp_path, flipped):
    from conftest import marker_world

    seq = Arti4DSequence(write_arti4d(tmp_path, n=6, flipped=flipped))
    points = np.array([marker_world(seq[i]) for i in (0, 5)])
    # Both frames' back-projections land on the marker (pixel quantisation: a few mm at 2 m, f = 60 px).
    np.testing.assert_allclose(points, [MARKER_W, MARKER_W], atol=0.03)
    for i in (0, 5):
        expected = physical_camera_pose(i) @ (RZ180 if flipped else np.eye(4))
        np.testing.assert_allclose(seq[i].T_wc, expected, atol=1e-6)


def test_ignoring_the_flip_would_misplace_the_point(tmp_path):
    from conftest import marker_world

    path = write_arti4d(tmp_path, n=6, flipped=True)
    seq = Arti4DSequence(path)
    seq.calibration.flipped = False
    seq.gt.T_wc = seq._gt_poses(0.05)
    assert np.linalg.norm(marker_world(seq[5]) - MARKER_W) > 0.1


def test_arti4d_reader_fields(arti4d_seq):
    seq = open_source(arti4d_seq)
    assert isinstance(seq, Arti4DSequence) and len(seq) == 8 and seq.name == "seq_a"
    f = seq[3]
    assert f.rgb.dtype == np.uint8 and f.rgb.shape == (60, 80, 3)
    assert f.depth.dtype == np.float32 and 1.0 < np.nanmedian(f.depth) < 3.0  # millimetres → metres
    assert f.hand_mask.dtype == bool and f.hand_mask.sum() == (10 + 3) * 12
    np.testing.assert_allclose(np.diff(seq.timestamps), 1 / 15, atol=1e-6)  # from the file names
    assert seq.timestamps[0] == pytest.approx(1_700_000_000.0)
    assert [(s.start, s.end) for s in seq.gt.segments] == [(1, 5)]  # only VERIFIED cues
    door, drawer = seq.gt.axes["door_1"], seq.gt.axes["drawer_1"]
    np.testing.assert_allclose(door.axis, [0, 0, 1])  # normalised
    assert (door.type, door.difficulty) == ("revolute", "EASY")
    assert (drawer.type, drawer.difficulty) == ("prismatic", "HARD")
    assert seq.gt.has_hand_masks


def test_synthetic_convention_calibration_inside_sequence(tmp_path):
    seq = Arti4DSequence(write_arti4d(tmp_path, n=6, flipped=False, in_sequence_calibration=True))
    assert seq.calibration.flipped is False
    np.testing.assert_allclose(seq[1].T_wc, physical_camera_pose(1), atol=1e-6)


def test_pose_beyond_tolerance_leaves_frame_without_pose(arti4d_seq, caplog):
    with caplog.at_level(logging.WARNING):
        seq = Arti4DSequence(arti4d_seq, pose_tolerance=0.001)  # the tracker is 4 ms late
    assert seq[0].T_wc is None and "no pose within" in caplog.text


def test_corrupt_images_raise_frame_error(arti4d_seq):
    seq = Arti4DSequence(arti4d_seq)
    seq._rgb[2].write_bytes(b"\xff\xd8 not a jpeg")
    seq._depth[4].write_bytes(b"\x89PNG broken")
    for i in (2, 4):
        with pytest.raises(FrameError, match=seq._rgb[i].name if i == 2 else seq._depth[i].name):
            seq[i]
    assert seq[3].rgb.shape == (60, 80, 3)


def test_rgb_depth_count_mismatch_pairs_by_timestamp(arti4d_seq, caplog):
    """A colour frame without its depth image stays in the index (frame indices are the colour
    images') and reads as a missing frame."""
    sorted((arti4d_seq / "depth").glob("*.png"))[2].unlink()
    with caplog.at_level(logging.WARNING):
        seq = Arti4DSequence(arti4d_seq)
    assert len(seq) == 8 and "8 rgb and 7 depth images; 1 colour frames have no depth" in caplog.text
    with pytest.raises(FrameError, match="no depth image within 20 ms") as e:
        seq[2]
    assert e.value.kind == "missing" and seq[3].index == 3


def test_missing_pieces_name_the_path(tmp_path, arti4d_seq):
    with pytest.raises(InputError, match="sequence directory not found"):
        open_source(tmp_path / "nope")
    (arti4d_seq / "rgb" / "camera_info.txt").unlink()
    with pytest.raises(InputError, match="camera_info.txt: cannot read"):
        Arti4DSequence(arti4d_seq)
    shutil.rmtree(arti4d_seq / "depth")
    with pytest.raises(InputError, match="depth: missing folder"):
        Arti4DSequence(arti4d_seq)


def test_no_depth_for_any_frame_is_bad_input(arti4d_seq):
    for p in (arti4d_seq / "depth").glob("*.png"):
        p.rename(p.with_name(p.stem.replace("_17", "_16") + ".png"))  # timestamps years earlier
    with pytest.raises(InputError, match="no rgb image has a depth image"):
        Arti4DSequence(arti4d_seq)


def test_bad_cues_and_axes(arti4d_seq):
    (arti4d_seq / "matched_cues.csv").write_text("CUE_START,CUE_END,VERIFICATION\n9,3,VERIFIED\n")
    with pytest.raises(InputError, match="matched_cues.csv:2: CUE_END 3 is before"):
        Arti4DSequence(arti4d_seq)
    (arti4d_seq / "matched_cues.csv").write_text("A,B\n")
    with pytest.raises(InputError, match="CUE_START, CUE_END"):
        Arti4DSequence(arti4d_seq)
    (arti4d_seq / "matched_cues.csv").unlink()
    (arti4d_seq / "seq_a.json").write_text('{"door": {"position": [0, 0, 0], "axis": [0, 0, 0]}}')
    with pytest.raises(InputError, match="seq_a.json: 'door' has a non-finite or zero axis"):
        Arti4DSequence(arti4d_seq)


def test_tum_reader(tum_seq):
    seq = open_source(tum_seq)
    assert isinstance(seq, TumSequence) and len(seq) == 6
    np.testing.assert_allclose(seq.K[0], [517.3, 0, 318.6])  # freiburg1 factory intrinsics
    f = seq[2]
    assert f.depth.dtype == np.float32 and 1.0 < np.median(f.depth) < 3.0  # 5000 units per metre
    np.testing.assert_allclose(f.T_wc, physical_camera_pose(2), atol=1e-6)
    assert seq.timestamps[1] - seq.timestamps[0] == pytest.approx(1 / 30, abs=1e-6)  # written with 6 decimals


def test_tum_bad_list_line(tum_seq):
    (tum_seq / "depth.txt").write_text("# depth\nnot-a-number depth/x.png\n")
    with pytest.raises(InputError, match="depth.txt:2: expected 'timestamp filename'"):
        TumSequence(tum_seq)
