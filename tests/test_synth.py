"""`artistream synth`: layout, reader round trip, and the physical consistency of generated data:
static geometry and colour agree across frames under the ground-truth poses,
part points move by exactly exp(ξθ) about the ground-truth axis, hand masks cover the rendered hand."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest
import yaml

from streamer.sources.arti4d import Arti4DSequence
from streamer.synth import HARD_RULE, generate
from streamer.synth.sensor import depth_sigma
from streamer.synth.truth import frame_stems, load_axes, load_truth, move_pixels, read_cues

SIZE = (256, 192)
FRAMES = 240


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "kitchen_s3"
    generate(out, scene="kitchen", preset="easy", seed=3, frames=FRAMES, size=SIZE, progress=False)
    return out


@pytest.fixture(scope="module")
def reader(seq):
    return Arti4DSequence(seq)


def test_layout_is_spec5(seq):
    name = seq.name
    stems = frame_stems(seq)
    assert len(stems) == FRAMES
    assert all(s.startswith(f"{name}_") for s in stems)
    ts = [int(s.rsplit("_", 1)[1]) for s in stems]
    assert len(str(ts[0])) == 19 and np.all(np.diff(ts) == round(1e9 / 15))
    for sub, ext in (("depth", "png"), ("hand_masks", "png"), ("labels", "png")):
        assert sorted(p.stem for p in (seq / sub).glob(f"*.{ext}")) == sorted(stems)
    depth = cv2.imread(str(seq / "depth" / f"{stems[0]}.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == SIZE[::-1]
    rgb = cv2.imread(str(seq / "rgb" / f"{stems[0]}.jpg"))
    assert rgb.shape == (*SIZE[::-1], 3)
    info = dict(line.split(": ", 1) for line in (seq / "rgb" / "camera_info.txt").read_text().splitlines())
    assert info["width"] == str(SIZE[0]) and info["height"] == str(SIZE[1])
    assert info["distortion_model"] == "plumb_bob"
    assert len(info["K"].strip("()").split(",")) == 9 and len(info["P"].strip("()").split(",")) == 12
    assert (seq / "depth" / "camera_info.txt").read_text() == (seq / "rgb" / "camera_info.txt").read_text()
    with open(seq / "odom" / f"{name}.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["timestamp", "x", "y", "z", "qx", "qy", "qz", "qw"]
    # The authors' loader reads `timestamp` as float seconds and takes, for each image, the row nearest to
    # the name's nanoseconds read as seconds (its first 10 digits, a point, the rest): that is the image's own.
    odom_s = np.array([float(r[0]) for r in rows[1:]])
    image_s = np.array([float(str(t)[:10] + "." + str(t)[10:]) for t in ts])
    assert np.argmin(np.abs(odom_s[None] - image_s[:, None]), axis=1).tolist() == list(range(FRAMES))
    assert np.abs(odom_s - image_s).max() < 1e-6
    tf = json.loads((seq / "azure_tf.json").read_text())
    assert tf["flipped"] is False and set(tf) == {"depth_T_rgb", "base_T_depth", "flipped"}
    # the calibration is not the identity, so the reader's composition is exercised
    assert np.linalg.norm([tf["base_T_depth"]["translation"][k] for k in "xyz"]) > 0.05
    axes = load_axes(seq)
    cues = read_cues(seq)
    assert len(cues) >= 2 and {o for _, _, o in cues} == set(axes)
    for entry in axes.values():
        assert entry["type"] in ("revolute", "prismatic")
        assert abs(np.linalg.norm(entry["axis"]) - 1) < 1e-9
    meta = yaml.safe_load((seq / "metadata.yaml").read_text())
    assert set(meta["objects"]) == set(axes)
    for name_, o in meta["objects"].items():
        assert o["type"] == axes[name_]["type"] and o["difficulty"] in ("EASY", "HARD")
    truth = load_truth(seq)
    assert truth.theta.shape == (FRAMES, len(axes)) and truth.names == list(axes)


def test_the_authors_loader_rules_read_the_same_camera_poses(seq, reader):
    """The published Arti4D loader's parsing, restated: images and depth paired by sorted file name; the
    image's time is its name's nanoseconds read as seconds (10 digits, a point, the rest); the odometry row
    nearest in `timestamp` (a float) is taken; pose = odom · base_T_depth · depth_T_rgb (rotations read
    from the calibration's values in file order, x y z w); its flip comes from its own config (false here).
    Those poses are the ones our reader gives."""
    from scipy.spatial.transform import Rotation

    rgb, depth = sorted((seq / "rgb").glob("*.jpg")), sorted((seq / "depth").glob("*.png"))
    assert [p.stem for p in rgb] == [p.stem for p in depth]
    tf = json.loads((seq / "azure_tf.json").read_text())

    def transform(entry):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(list(entry["rotation"].values())).as_matrix()
        T[:3, 3] = list(entry["translation"].values())
        return T

    with open(seq / "odom" / f"{seq.name}.csv") as f:
        rows = [{k.strip(): float(v) for k, v in row.items()} for row in csv.DictReader(f)]
    times = np.array([r["timestamp"] for r in rows])
    for i in (0, FRAMES // 2, FRAMES - 1):
        stamp = str(int(float(rgb[i].stem.split("_")[-1])))
        r = rows[int(np.argmin(np.abs(times - float(stamp[:10] + "." + stamp[10:]))))]
        odom = np.eye(4)
        odom[:3, :3] = Rotation.from_quat([r["qx"], r["qy"], r["qz"], r["qw"]]).as_matrix()
        odom[:3, 3] = [r["x"], r["y"], r["z"]]
        T_wc = odom @ transform(tf["base_T_depth"]) @ transform(tf["depth_T_rgb"])
        np.testing.assert_allclose(T_wc, reader.gt.T_wc[i], atol=1e-6)


def test_scene_mesh_is_what_the_first_frame_sees(seq, reader):
    """compressed_mesh.ply is the scene at the first frame's configuration, in the world of the poses:
    frame 0's depth, back-projected with its ground-truth pose, lies on it (the sensor's noise aside)."""
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(seq / "compressed_mesh.ply"))
    assert len(mesh.triangles) > 100 and mesh.has_vertex_colors()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    f = reader[0]
    v, u = np.nonzero((f.depth > 0) & ~f.hand_mask)
    z = f.depth[v, u]
    p_c = np.c_[(u - f.K[0, 2]) * z / f.K[0, 0], (v - f.K[1, 2]) * z / f.K[1, 1], z]
    p_w = p_c @ f.T_wc[:3, :3].T + f.T_wc[:3, 3]
    d = scene.compute_distance(o3d.core.Tensor(p_w.astype(np.float32))).numpy()
    assert np.median(d) < 0.01 and np.quantile(d, 0.9) < 0.03


def test_reader_reads_synthetic_sequence(seq, reader):
    """The Arti4D reader's code path: same frames, K, poses, axes, cues, hand masks."""
    assert len(reader) == FRAMES
    f = reader[10]
    assert f.rgb.shape == (*SIZE[::-1], 3) and f.depth.dtype == np.float32
    raw = cv2.imread(str(seq / "depth" / f"{frame_stems(seq)[10]}.png"), cv2.IMREAD_UNCHANGED)
    assert np.allclose(f.depth[raw > 0], raw[raw > 0] / 1000.0)
    assert f.T_wc is not None and np.isfinite(reader.gt.T_wc).all()
    assert reader.gt.has_hand_masks and f.hand_mask is not None
    assert set(reader.gt.axes) == set(load_axes(seq))
    assert all(
        a.type in ("revolute", "prismatic") and a.difficulty in ("EASY", "HARD")
        for a in reader.gt.axes.values()
    )
    assert [(s.start, s.end, s.object) for s in reader.gt.segments] == read_cues(seq)
    # composition world_T_base · base_T_depth · depth_T_rgb, computed here independently
    tf = json.loads((seq / "azure_tf.json").read_text())
    from scipy.spatial.transform import Rotation

    def T(d):
        M = np.eye(4)
        M[:3, :3] = Rotation.from_quat([d["rotation"][k] for k in "xyzw"]).as_matrix()
        M[:3, 3] = [d["translation"][k] for k in "xyz"]
        return M

    row = np.loadtxt(seq / "odom" / f"{seq.name}.csv", delimiter=",", skiprows=1)[10]
    B = np.eye(4)
    B[:3, :3] = Rotation.from_quat(row[4:8]).as_matrix()
    B[:3, 3] = row[1:4]
    assert np.allclose(B @ T(tf["base_T_depth"]) @ T(tf["depth_T_rgb"]), f.T_wc, atol=1e-7)


def _backproject(depth, K, T_wc, mask):
    v, u = np.nonzero(mask & (depth > 0))
    z = depth[v, u]
    p = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
    return u, v, p @ T_wc[:3, :3].T + T_wc[:3, 3]


def _project(p_w, K, T_wc, shape):
    Tcw = np.linalg.inv(T_wc)
    q = p_w @ Tcw[:3, :3].T + Tcw[:3, 3]
    u = np.round(K[0, 0] * q[:, 0] / q[:, 2] + K[0, 2]).astype(int)
    v = np.round(K[1, 1] * q[:, 1] / q[:, 2] + K[1, 2]).astype(int)
    ok = (q[:, 2] > 0.1) & (u >= 0) & (u < shape[1]) & (v >= 0) & (v < shape[0])
    return u, v, q[:, 2], ok


def _sample_depth(depth, uv):
    """Bilinear depth at sub-pixel positions; NaN where a neighbour is invalid or at a discontinuity
    (on slanted surfaces rounding to the nearest pixel would cost centimetres)."""
    u0 = np.floor(uv[:, 0]).astype(int)
    v0 = np.floor(uv[:, 1]).astype(int)
    ok = (u0 >= 0) & (u0 < depth.shape[1] - 1) & (v0 >= 0) & (v0 < depth.shape[0] - 1)
    out = np.full(len(uv), np.nan)
    spread = np.full(len(uv), np.nan)
    u0, v0, a, b = u0[ok], v0[ok], uv[ok, 0] - u0[ok], uv[ok, 1] - v0[ok]
    q = np.stack([depth[v0, u0], depth[v0, u0 + 1], depth[v0 + 1, u0], depth[v0 + 1, u0 + 1]], 1)
    z = (1 - a) * (1 - b) * q[:, 0] + a * (1 - b) * q[:, 1] + (1 - a) * b * q[:, 2] + a * b * q[:, 3]
    good = (q.min(1) > 0) & (q.max(1) - q.min(1) < 0.05)
    out[np.flatnonzero(ok)[good]] = z[good]
    spread[np.flatnonzero(ok)[good]] = (q.max(1) - q.min(1))[good]
    return out, spread


def _quiet_pairs(seq, truth, step=6):
    """Frame pairs (i, j) outside every interaction, with no part moving between them."""
    cues = read_cues(seq)
    busy = np.zeros(FRAMES, bool)
    for s, e, _ in cues:
        busy[max(s - 2, 0) : e + 3] = True
    quiet = [i for i in range(FRAMES) if not busy[i]]
    pairs = []
    for i in quiet:
        j = i + step
        if j < FRAMES and not busy[i : j + 1].any() and np.allclose(truth.theta[i], truth.theta[j]):
            pairs.append((i, j))
    return pairs[::5]


def test_static_depth_and_colour_agree_under_gt_poses(seq, reader):
    truth = load_truth(seq)
    pairs = _quiet_pairs(seq, truth)
    assert len(pairs) >= 3
    K = reader.K
    for i, j in pairs[:6]:
        fi, fj = reader[i], reader[j]
        assert not fi.hand_mask.any() and not fj.hand_mask.any()
        u, v, p_w = _backproject(fi.depth, K, fi.T_wc, np.ones(fi.depth.shape, bool))
        uj, vj, zj_pred, ok = _project(p_w, K, fj.T_wc, fj.depth.shape)
        zj = fj.depth[vj[ok], uj[ok]]
        valid = zj > 0
        dz = (zj_pred[ok] - zj)[valid]
        zmed = float(np.median(zj[valid]))
        # two independent noisy measurements: σ√2, plus rounding to the nearest pixel on slopes
        assert abs(np.median(dz)) < 2 * depth_sigma(zmed)
        assert np.median(np.abs(dz)) < 3 * np.sqrt(2) * depth_sigma(zmed) + 0.002
        # colour: bilinear resampling and exposure drift aside, the same surface has the same colour
        gi = cv2.cvtColor(fi.rgb, cv2.COLOR_RGB2GRAY).astype(float)[v[ok], u[ok]]
        gj = cv2.cvtColor(fj.rgb, cv2.COLOR_RGB2GRAY).astype(float)[vj[ok], uj[ok]]
        close = np.abs(dz) < 0.02
        gi, gj = gi[valid][close], gj[valid][close]
        gain = np.median(gj) / np.median(gi)
        assert 0.8 < gain < 1.25
        assert np.median(np.abs(gj - gain * gi)) < 12


def test_static_check_detects_a_wrong_pose(seq, reader):
    """The consistency check above fails when the pose is off by 2 cm (the check can fail)."""
    truth = load_truth(seq)
    i, j = _quiet_pairs(seq, truth)[0]
    fi, fj = reader[i], reader[j]
    T_bad = fj.T_wc.copy()
    T_bad[:3, 3] += T_bad[:3, 2] * 0.02
    u, v, p_w = _backproject(fi.depth, reader.K, fi.T_wc, np.ones(fi.depth.shape, bool))
    uj, vj, zp, ok = _project(p_w, reader.K, T_bad, fj.depth.shape)
    zj = fj.depth[vj[ok], uj[ok]]
    dz = (zp[ok] - zj)[zj > 0]
    assert abs(np.median(dz)) > 2 * depth_sigma(float(np.median(zj[zj > 0])))


def _part_check(reader, truth, axes, k, i, j, model_labels):
    """Move part-k pixels of frame i to frame j with the ground truth (labels `model_labels` choose the
    motion model: k = exp(ξθ), 0 = static) and compare with frame j. Returns (fraction landing on the
    part, fraction seen at the predicted depth, fraction predicted in front of the seen surface, bias)."""
    K = reader.K
    fi, fj = reader[i], reader[j]
    li, lj = truth.labels(i), truth.labels(j)
    u, v, _ = _backproject(fi.depth, K, fi.T_wc, li == k)
    z = fi.depth[v, u]
    lab = np.full(len(u), model_labels, np.uint8)
    uvj, zj_pred = move_pixels(np.stack([u, v], 1), z, lab, i, j, K, reader.gt.T_wc, axes, truth)
    uj, vj = np.round(uvj[:, 0]).astype(int), np.round(uvj[:, 1]).astype(int)
    ok = (uj >= 0) & (uj < SIZE[0]) & (vj >= 0) & (vj < SIZE[1])
    ok[ok] = lj[vj[ok], uj[ok]] != 255  # hidden by the hand
    # labels are exact: the moved points land on the part (a pixel of slack at its outline)
    on_part = cv2.dilate((lj == k).astype(np.uint8), np.ones((3, 3), np.uint8))[vj[ok], uj[ok]] > 0
    zj, spread = _sample_depth(fj.depth, uvj[ok])
    fin = np.isfinite(zj)
    dz, zj, spread = (zj_pred[ok] - zj)[fin], zj[fin], spread[fin]
    tol = 3 * np.sqrt(2) * depth_sigma(float(np.median(zj))) + 0.003
    # a z-buffer test: a moved point is either seen where predicted, or hidden behind a nearer surface
    # (dz > 0: the part itself as it turns); never in front of what is seen. Slack: the depth change
    # across one pixel (slanted surfaces seen at grazing angles).
    seen = np.abs(dz) < tol + spread
    in_front = dz < -(tol + spread)
    bias = abs(np.median(dz[seen])) / tol if seen.any() else np.inf
    return on_part.mean(), seen.mean(), in_front.mean(), bias


def test_part_points_move_by_exp_xi_theta(seq, reader):
    truth = load_truth(seq)
    axes = load_axes(seq)
    checked = 0
    for s, e, obj in read_cues(seq):
        k = truth.names.index(obj) + 1
        th = truth.theta[:, k - 1]
        moving = np.flatnonzero(np.abs(np.diff(th)) > 1e-4) + 1
        moving = moving[(moving >= s) & (moving <= e)]
        if len(moving) < 8:
            continue
        # pairs two frames apart in which the part's visible area hardly changes (little self-occlusion)
        pairs = []
        for i in moving[2:-3:3]:
            i, j = int(i), int(i) + 2
            ni, nj = np.count_nonzero(truth.labels(i) == k), np.count_nonzero(truth.labels(j) == k)
            if ni > 300 and 0.85 < nj / ni < 1.2 and abs(th[j] - th[i]) > 1e-3:
                pairs.append((i, j))
        for i, j in pairs[:: max(1, len(pairs) // 2)][:2]:
            on_part, seen, in_front, bias = _part_check(reader, truth, axes, k, i, j, k)
            assert on_part > 0.95 and seen > 0.75 and in_front < 0.05 and bias < 1 / 3, (
                obj,
                i,
                j,
                on_part,
                seen,
                in_front,
                bias,
            )
            # the check can fail: the same points under a static model do not fit frame j
            on_s, seen_s, front_s, bias_s = _part_check(reader, truth, axes, k, i, j, 0)
            assert seen_s < seen - 0.1 or front_s > 0.1 or bias_s > 1 / 3, (
                obj,
                on_s,
                seen_s,
                front_s,
                bias_s,
            )
            checked += 1
    assert checked >= 2


def test_hand_masks_cover_the_rendered_hand(seq, reader):
    truth = load_truth(seq)
    cues = read_cues(seq)
    inside = np.zeros(FRAMES, bool)
    for s, e, _ in cues:
        inside[s : e + 1] = True
    for i in range(0, FRAMES, 3):
        f = reader[i]
        lab = truth.labels(i)
        assert np.array_equal(f.hand_mask, lab == 255)
        if not inside[i]:
            assert not f.hand_mask.any(), f"hand visible outside the interactions at frame {i}"
    for s, e, _ in cues:
        mid = (s + e) // 2
        f = reader[mid]
        m = f.hand_mask
        assert m.sum() > 0.01 * m.size
        # the masked pixels are the hand: skin-coloured and within arm's reach of the camera
        r, g, b = (np.median(f.rgb[..., c][m].astype(float)) for c in range(3))
        assert r > g > b
        z = f.depth[m & (f.depth > 0)]
        assert np.median(z) < 0.9


def test_hard_preset_missing_depth_repeats_and_hand_left_in_view(tmp_path):
    """kitchen/hard/seed 9 (240 frames): a dark drawer operated twice with the hand left in view in
    between, then a glass door twice. The data shows it: little depth on those parts, the hand mask
    non-empty between the two drawer interactions, both objects HARD with the rule's reasons."""
    out = generate(
        tmp_path / "kitchen_h9",
        scene="kitchen",
        preset="hard",
        seed=9,
        frames=240,
        size=(160, 120),
        progress=False,
    )
    cues = read_cues(out)
    objs = [o for _, _, o in cues]
    assert len(objs) > len(set(objs))  # repeated interactions with one object
    meta = yaml.safe_load((out / "metadata.yaml").read_text())
    poor = [d for d in meta["interactions"] if d["depth_coverage"] < 0.6]
    assert poor and all(meta["objects"][d["object"]]["difficulty"] == "HARD" for d in poor)
    assert {meta["objects"][d["object"]]["appearance"] for d in poor} <= {"dark", "metal", "glass"}
    truth = load_truth(out)
    left_in_view = [d for d in meta["interactions"][:-1] if not d["retracted"]]
    assert left_in_view
    # a frame between the first interaction and the next: the resting hand is in view
    (_, e0, _), (s1, _, _) = cues[0], cues[1]
    gap = range(e0 + 1, s1)
    assert not meta["interactions"][0]["retracted"] and len(gap) > 0
    assert all(np.any(truth.labels(i) == 255) for i in gap)


@pytest.mark.slow
def test_a_part_hidden_behind_another_open_part_is_hard(tmp_path):
    """lab/easy/seed 4: drawer_2 is left open, and drawer_1 below it is operated while drawer_2's front
    hides it, until it is pulled out about half-way through its interaction. Every query placed
    around the hand then lands on drawer_2, so such an interaction is HARD however easy the rest."""
    out = generate(tmp_path / "lab_e4", scene="lab", preset="easy", seed=4, frames=450,
                   size=(160, 120), progress=False)
    meta = yaml.safe_load((out / "metadata.yaml").read_text())
    by_object = {d["object"]: d for d in meta["interactions"]}
    hidden = by_object["drawer_1"]
    assert 0.3 < hidden["part_visible"] < HARD_RULE["min_part_visible"]
    assert hidden["depth_coverage"] >= 0.6 and hidden["hand_visible"] >= 0.7 and hidden["retracted"]
    assert hidden["difficulty"] == "HARD" and meta["objects"]["drawer_1"]["difficulty"] == "HARD"
    assert all(d["part_visible"] == 1.0 for d in meta["interactions"] if d is not hidden)
