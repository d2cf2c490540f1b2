"""Damaged and malformed inputs: each is a skipped-and-counted frame or an InputError (exit status 2)
naming the file, never a silently wrong frame, a traceback or a hang."""

from __future__ import annotations

import json
import shutil
import threading

import cv2
import numpy as np
import pytest
from conftest import write_arti4d, write_tum

from estimator.frame import Frame
from streamer.cli import main
from streamer.config import ConfigError, load_config
from streamer.errors import FrameError, InputError
from streamer.playback import Playback, Skipped
from streamer.sources.arti4d import Arti4DSequence
from streamer.sources.tum import TumSequence


def _truncate(path, keep=0.5):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


# --- damaged and missing image files ---------------------------------------------------------------

def test_truncated_jpeg_is_a_corrupt_frame_not_a_grey_one(arti4d_seq):
    """libjpeg decodes a truncated JPEG with a warning only; the frame must not be used."""
    seq = Arti4DSequence(arti4d_seq)
    _truncate(seq._rgb[2])
    with pytest.raises(FrameError, match=rf"{seq._rgb[2].name}: cannot decode image \(truncated JPEG") as e:
        seq[2]
    assert e.value.kind == "corrupt"
    items = list(Playback(seq))
    assert [x.index for x in items if isinstance(x, Skipped)] == [2] and items[2].error.kind == "corrupt"


def test_zero_padded_jpeg_still_decodes(arti4d_seq):
    seq = Arti4DSequence(arti4d_seq)
    before = seq[1].rgb
    seq._rgb[1].write_bytes(seq._rgb[1].read_bytes() + b"\0" * 64)
    np.testing.assert_array_equal(seq[1].rgb, before)


@pytest.mark.parametrize("which", ["depth", "mask"])
def test_truncated_png_is_a_corrupt_frame(arti4d_seq, which):
    seq = Arti4DSequence(arti4d_seq)
    path = (seq._depth if which == "depth" else seq._masks)[3]
    _truncate(path, 0.9)
    with pytest.raises(FrameError, match=rf"{path.name}: cannot decode .* \(truncated PNG") as e:
        seq[3]
    assert e.value.kind == "corrupt"


def test_truncated_frame_is_fatal_with_strict(tmp_path):
    seq = write_arti4d(tmp_path, n=8)
    _truncate(sorted((seq / "rgb").glob("*.jpg"))[4])
    assert main(["--quiet", "run", str(seq), "--results", str(tmp_path / "r.json")]) == 0
    assert main(["--quiet", "run", str(seq), "--strict", "--results", str(tmp_path / "s.json")]) == 2


def test_colour_frame_without_depth_is_missing_not_dropped(arti4d_seq):
    depth = sorted((arti4d_seq / "depth").glob("*.png"))
    depth[5].rename(depth[5].with_name(depth[5].stem[:-10] + "9999999999.png"))  # far from every rgb stamp
    seq = Arti4DSequence(arti4d_seq)
    assert len(seq) == 8
    with pytest.raises(FrameError, match="no depth image within 20 ms") as e:
        seq[5]
    assert e.value.kind == "missing"
    skipped = [x for x in Playback(seq) if isinstance(x, Skipped)]
    assert [(x.index, x.error.kind) for x in skipped] == [(5, "missing")]


def test_depth_file_deleted_after_opening_is_missing(arti4d_seq):
    seq = Arti4DSequence(arti4d_seq)
    seq._depth[1].unlink()
    with pytest.raises(FrameError, match="depth image file is missing") as e:
        seq[1]
    assert e.value.kind == "missing"


def test_tum_listed_depth_absent_and_rgb_without_depth_are_missing(tmp_path):
    seq_dir = write_tum(tmp_path, n=6)
    lines = (seq_dir / "depth.txt").read_text().splitlines()
    (seq_dir / "depth.txt").write_text("\n".join(lines[:3] + lines[4:]) + "\n")  # frame 2 has no entry
    next(iter(sorted((seq_dir / "depth").glob("*.png"))[4:5])).unlink()  # frame 4's listed file is gone
    seq = TumSequence(seq_dir)
    assert len(seq) == 6
    for i in (2, 4):
        with pytest.raises(FrameError) as e:
            seq[i]
        assert e.value.kind == "missing"
    assert seq[3].depth.shape == (60, 80)


def test_well_formed_sequences_keep_every_frame(arti4d_seq, tum_seq):
    assert len(Arti4DSequence(arti4d_seq)) == 8 and len(TumSequence(tum_seq)) == 6
    assert not [x for x in Playback(Arti4DSequence(arti4d_seq)) if isinstance(x, Skipped)]


# --- playback ----------------------------------------------------------------------------------------

class BrokenSource:
    name = "broken"

    def __init__(self, n=10, bad=3):
        self.timestamps = np.arange(n) / 100.0
        self.bad = bad

    def __len__(self):
        return len(self.timestamps)

    def __getitem__(self, i):
        if i == self.bad:
            raise RuntimeError(f"decoder crashed on frame {i}")
        return Frame(i, float(self.timestamps[i]), np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.float32),
                     np.eye(3))


def _consume(pb, seconds=5.0):
    """Iterate in a thread: (frames got, the exception raised); fails instead of hanging."""
    got, error = [], []

    def run():
        try:
            got.extend(x.index for x in pb)
        except BaseException as e:
            error.append(e)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), "playback hangs"
    return got, (error[0] if error else None)


@pytest.mark.parametrize("realtime", [False, True])
def test_an_exception_in_the_decode_thread_reaches_the_consumer(realtime):
    # The last frame fails: realtime playback decodes every frame whose successor is not yet due.
    got, error = _consume(Playback(BrokenSource(n=5, bad=4), realtime=realtime))
    assert isinstance(error, RuntimeError) and "frame 4" in str(error)
    assert got == [0, 1, 2, 3] if not realtime else set(got) <= {0, 1, 2, 3}


def test_negative_start_is_bad_input_not_a_hang():
    with pytest.raises(InputError, match="--start"):
        Playback(BrokenSource(), start=-5)


# --- text files that are not UTF-8 -------------------------------------------------------------------

BAD = b"timestamp \xff\xfe\x00 caf\xe9\n"


def _arti4d_file(seq, name):
    return {"camera_info": seq / "rgb" / "camera_info.txt", "calibration": seq.parents[1] / "meta" / "calibration"
            / "azure_tf.json", "odom": seq / "odom" / "seq_a.csv", "axes": seq / "seq_a.json",
            "cues": seq / "matched_cues.csv", "metadata": seq.parents[1] / "metadata.yaml"}[name]


@pytest.mark.parametrize("name", ["camera_info", "calibration", "odom", "axes", "cues", "metadata"])
def test_arti4d_text_file_not_utf8_names_it(arti4d_seq, name):
    path = _arti4d_file(arti4d_seq, name)
    path.write_bytes(BAD)
    with pytest.raises(InputError, match=rf"{path.name}: not UTF-8 text \(byte 0xff on line 1\)"):
        Arti4DSequence(arti4d_seq)


@pytest.mark.parametrize("name", ["rgb.txt", "depth.txt", "groundtruth.txt"])
def test_tum_text_file_not_utf8_names_it(tum_seq, name):
    (tum_seq / name).write_bytes(b"# ok\n" + BAD)
    with pytest.raises(InputError, match=rf"{name}: not UTF-8 text \(byte 0xff on line 2\)"):
        TumSequence(tum_seq)


@pytest.mark.parametrize("name", ["traj.txt", "odom.csv", "cam_trajectory.csv"])
def test_trajectory_not_utf8_names_it(tmp_path, name):
    from streamer.poses.file import TrajectoryFilePoses

    (tmp_path / name).write_bytes(BAD)
    with pytest.raises(InputError, match=rf"{name}: not UTF-8 text"):
        TrajectoryFilePoses(tmp_path / name, np.arange(3.0))


def test_registration_and_sturm_not_utf8_exit_2(tmp_path, capsys):
    from streamer.formats import read_registration

    (tmp_path / "registration_matrix.json").write_bytes(BAD)
    with pytest.raises(InputError, match="registration_matrix.json: not UTF-8 text"):
        read_registration(tmp_path / "registration_matrix.json")
    (tmp_path / "door.txt").write_bytes(BAD)
    assert main(["fit-poses", str(tmp_path / "door.txt")]) == 2
    assert "door.txt: not UTF-8 text" in capsys.readouterr().err


def test_config_file_not_utf8_is_a_config_error(tmp_path, capsys):
    (tmp_path / "bad.yaml").write_bytes(b"hands:\n  window: \xff\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not UTF-8 text \(byte 0xff on line 2\)"):
        load_config([tmp_path / "bad.yaml"])
    assert main(["fit-poses", "x.txt", "--config", str(tmp_path / "bad.yaml")]) == 2
    err = capsys.readouterr().err
    assert "not UTF-8 text" in err and err.count("\n") == 1


# --- crashes that are bad input ----------------------------------------------------------------------

def test_hand_mask_of_the_wrong_size_is_a_corrupt_frame(arti4d_seq):
    seq = Arti4DSequence(arti4d_seq)
    cv2.imwrite(str(seq._masks[2]), np.zeros((30, 40), np.uint8))
    with pytest.raises(FrameError, match=rf"{seq._masks[2].name}: mask is 40x30, the colour image 80x60") as e:
        seq[2]
    assert e.value.kind == "corrupt"


def test_short_row_of_matched_cues_names_the_line(arti4d_seq):
    (arti4d_seq / "matched_cues.csv").write_text("CUE_START,CUE_END,VERIFICATION\n1,5,VERIFIED\n\n2,3\n")
    with pytest.raises(InputError, match=r"matched_cues.csv:4: 2 fields, the header has 3"):
        Arti4DSequence(arti4d_seq)


def test_timestamp_beyond_64_bits_in_a_file_name_names_it(arti4d_seq):
    bad = arti4d_seq / "rgb" / "seq_a_99999999999999999999.jpg"
    shutil.copy(next((arti4d_seq / "rgb").glob("*.jpg")), bad)
    with pytest.raises(InputError, match=rf"{bad.name}: the timestamp 99999999999999999999 .* 64 bits"):
        Arti4DSequence(arti4d_seq)


# --- malformed ground truth --------------------------------------------------------------------------

@pytest.mark.parametrize("content, words", [
    ("[1, 2]", "seq_a.json: expected a JSON object"),
    ('{"door_1": {"position": [0, 0, 0], "axis": [0, 0, 1], "type": 3}}',
     "seq_a.json: 'door_1': 'type' must be a string"),
    ('{"door_1": [0, 0, 1]}', "seq_a.json: 'door_1' needs 'position' and 'axis'"),
    ('{"door_1": {"position": [0, 0, 0], "axis": [1e200, 1e200, 0]}}', "seq_a.json: 'door_1' has a non-finite"),
])
def test_malformed_axes_name_the_file_and_entry(arti4d_seq, content, words):
    (arti4d_seq / "seq_a.json").write_text(content)
    with pytest.raises(InputError, match=words.replace("[", r"\[")):
        Arti4DSequence(arti4d_seq)


@pytest.mark.parametrize("rows, words", [
    ("1,8,VERIFIED,door_1", "matched_cues.csv:2: cue 1-8 is outside the sequence's frames 0-7"),
    ("-1,3,VERIFIED,door_1", "matched_cues.csv:2: cue -1-3 is outside"),
    ("1,3,VERIFIED,oven_9", "matched_cues.csv:2: OBJECT 'oven_9' is not in seq_a.json"),
])
def test_cues_outside_the_sequence_or_of_unknown_objects(arti4d_seq, rows, words):
    (arti4d_seq / "matched_cues.csv").write_text(f"CUE_START,CUE_END,VERIFICATION,OBJECT\n{rows}\n")
    with pytest.raises(InputError, match=words):
        Arti4DSequence(arti4d_seq)


def test_rejected_cues_are_not_checked(arti4d_seq):
    (arti4d_seq / "matched_cues.csv").write_text("CUE_START,CUE_END,VERIFICATION,OBJECT\n"
                                                 "1,99,REJECTED,oven_9\n2,4,VERIFIED,door_1\n")
    assert [(s.start, s.end, s.object) for s in Arti4DSequence(arti4d_seq).gt.segments] == [(2, 4, "door_1")]


def test_yaml_errors_are_one_line_with_line_and_column(arti4d_seq, tmp_path):
    meta = arti4d_seq.parents[1] / "metadata.yaml"
    meta.write_text("SCENE:\n  seq_a: [1, 2\n  x: 3\n")
    with pytest.raises(InputError) as e:
        Arti4DSequence(arti4d_seq)
    assert "\n" not in str(e.value) and "metadata.yaml: not valid YAML (line 3, column 4:" in str(e.value)
    (tmp_path / "c.yaml").write_text("hands:\n  window: [\n")
    with pytest.raises(ConfigError) as e:
        load_config([tmp_path / "c.yaml"])
    assert "\n" not in str(e.value) and "c.yaml: not valid YAML (line 3, column 1:" in str(e.value)


def test_yaml_that_contains_itself_is_read_without_recursing_forever(arti4d_seq, tmp_path):
    meta = arti4d_seq.parents[1] / "metadata.yaml"
    meta.write_text("SCENE: &s\n  seq_a:\n    door_1: {type: revolute, difficulty: easy}\n    again: *s\n")
    assert Arti4DSequence(arti4d_seq).gt.axes["door_1"].type == "revolute"
    (tmp_path / "c.yaml").write_text("hands: &h {window: 3, more: *h}\n")
    with pytest.raises(ConfigError, match="hands.more"):
        load_config([tmp_path / "c.yaml"])


@pytest.mark.parametrize("override", ["hands.window=[", "hands.window=2001-13-01", "hands.window=.inf",
                                      "hands.window=!!int x"])
def test_bad_override_values_are_config_errors(override):
    with pytest.raises(ConfigError, match="hands.window"):
        load_config([], [override])


def test_depth_of_the_wrong_size_names_the_depth_file(arti4d_seq):
    seq = Arti4DSequence(arti4d_seq)
    cv2.imwrite(str(seq._depth[1]), np.zeros((30, 40), np.uint16))
    with pytest.raises(FrameError, match=rf"{seq._depth[1].name}: depth is 40x30, the colour image "
                                         rf"{seq._rgb[1].name} 80x60"):
        seq[1]


# --- outputs ---------------------------------------------------------------------------------------

def test_fit_poses_writes_null_not_nan(tmp_path, capsys, monkeypatch):
    import estimator.joint
    from estimator.types import JointEstimate

    joint = JointEstimate("revolute", np.array([0, 0, 1.0]), np.array([np.nan, 0, 0]), np.zeros(6),
                          np.array([0.0, 0.5]))  # axis_sigma_deg NaN: no covariance
    monkeypatch.setattr(estimator.joint, "fit_poses", lambda T, cfg: joint)
    (tmp_path / "p.txt").write_text("0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n")
    assert main(["fit-poses", str(tmp_path / "p.txt")]) == 0
    out = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"bare {c} in the JSON"))
    assert out["axis_sigma_deg"] is None and out["origin"] == [None, 0.0, 0.0]


def _linear():
    torch = pytest.importorskip("torch")
    return torch, torch.nn.Linear(2, 2)


@pytest.mark.parametrize("what", ["directory", "text", "empty", "zip", "tensor", "other weights"])
def test_bad_checkpoint_is_unavailable_naming_it(tmp_path, what):
    from estimator.tracking.cotracker import CoTrackerUnavailable, load_checkpoint

    torch, model = _linear()
    path = tmp_path / "ckpt.pth"
    if what == "directory":
        path = tmp_path
    elif what == "text":
        path.write_text("hello, not weights\n")
    elif what == "empty":
        path.write_bytes(b"")
    elif what == "zip":
        path.write_bytes(b"PK\x03\x04" + b"\x00garbage" * 20)
    elif what == "tensor":
        torch.save(torch.zeros(3), path)
    else:
        torch.save({"conv.weight": torch.zeros(3)}, path)
    with pytest.raises(CoTrackerUnavailable, match=rf"tracking.checkpoint: {path}: "):
        load_checkpoint(model, str(path))


# --- evaluate ---------------------------------------------------------------------------------------

def test_evaluate_scores_same_named_sequences_and_lists_a_broken_one(tmp_path, capsys):
    from streamer.synth import generate

    one = generate(tmp_path / "gen" / "x", scene="kitchen", preset="easy", seed=1, frames=30, size=(160, 120),
                   progress=False)
    root = tmp_path / "root"
    for parent in ("a", "b"):
        shutil.copytree(one, root / parent / "x")
    (root / "c" / "broken" / "rgb").mkdir(parents=True)
    (root / "c" / "broken" / "depth").mkdir()
    out = tmp_path / "out"
    assert main(["--quiet", "evaluate", str(root), "--out", str(out)]) == 1
    m = json.loads((out / "metrics.json").read_text())
    assert m["sequences"] == ["a/x", "b/x"] and list(m["broken"]) == ["c/broken"]
    assert (out / "runs" / "a" / "x.json").is_file() and (out / "runs" / "b" / "x.json").is_file()
    assert "could not be evaluated: c/broken" in capsys.readouterr().out
