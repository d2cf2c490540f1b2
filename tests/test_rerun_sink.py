"""The Rerun sink: `--rerun` parsing, the geometry it draws, and recordings read back.

A small fake-but-consistent stream stands in for the estimator: a camera sliding past a door that a
hand opens about a vertical axis; 2-D tracks are projections of 3-D points (half on the door, half
static), world tracks grow per chunk, and the live estimate converges onto the ground-truth axis.
The saved recording is checked with the real `rerun rrd verify` and read back with the SDK's reader.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

os.environ["RERUN_ANALYTICS"] = "0"

from estimator.frame import Frame  # noqa: E402
from estimator.geometry import so3_exp  # noqa: E402
from estimator.types import (  # noqa: E402
    REVOLUTE,
    ArticulationResult,
    BackEndOutput,
    FrontEndOutput,
    JointEstimate,
    SegmentEvent,
    StepOutput,
    WorldTracks,
)
from streamer.bench.sink_cost import measure_log_cost  # noqa: E402
from streamer.config import ConfigError, VizConfig  # noqa: E402
from streamer.sinks import NullSink, open_sink, parse_sink_spec  # noqa: E402
from streamer.sinks import blueprint as bp  # noqa: E402
from streamer.sinks.rerun_joints import joint_motion  # noqa: E402
from streamer.sinks.rerun_sink import RerunSink  # noqa: E402
from streamer.sinks.rerun_style import Trails2D, padded_strips  # noqa: E402
from streamer.sources.base import GroundTruth, GtAxis, GtSegment  # noqa: E402

RERUN = [sys.executable, "-m", "rerun"]

# -- a fake stream ----------------------------------------------------------------------------------

DOOR_O = np.array([0.6, 1.5, 0.0])  # a point on the hinge
DOOR_A = np.array([0.0, 0.0, 1.0])  # vertical hinge
SEG_START, SEG_OPEN, SEG_CLOSE = 8, 13, 60  # first frame, frame the segment opens, frame it closes


class FakeSource:
    def __init__(self, frames: list[Frame], gt: GroundTruth, name: str = "fake/door"):
        self.frames, self.gt, self.name = frames, gt, name
        self.timestamps = np.array([f.timestamp for f in frames])

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> Frame:
        return self.frames[i]


def _T_wc(f: int) -> np.ndarray:
    # Camera in a Z-up world, looking along +y (OpenCV axes: x right, y down, z forward).
    R = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [0.2 + 0.004 * f, 0.0, 0.8]
    return T


def _project(K, T_wc, p_w):
    p_c = (p_w - T_wc[:3, 3]) @ T_wc[:3, :3]
    return (p_c[:, :2] / p_c[:, 2:3]) @ K[:2, :2].T + K[:2, 2], p_c[:, 2]


def _image(rng, W: int, H: int) -> np.ndarray:
    """A camera-like image: smooth shading plus sensor noise (pure noise would be JPEG's worst case)."""
    import cv2

    coarse = rng.integers(0, 255, (max(H // 32, 2), max(W // 32, 2), 3)).astype(np.uint8)
    smooth = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC).astype(np.int16)
    return np.clip(smooth + rng.integers(-6, 7, (H, W, 3)), 0, 255).astype(np.uint8)


def fake_sequence(n: int = 80, size: tuple[int, int] = (160, 120), n_tracks: int = 24, seed: int = 0):
    """(source, [(frame, output)]) for a door opened by 60° during frames SEG_START..SEG_CLOSE-1."""
    rng = np.random.default_rng(seed)
    W, H = size
    fx = 0.8 * W
    K = np.array([[fx, 0, W / 2], [0, fx, H / 2], [0, 0, 1.0]])
    # Door points on a plane through the hinge (x from 0.6 to 1.0, z from 0.5 to 1.1); static on a wall.
    half = n_tracks // 2
    door0 = np.c_[rng.uniform(0.7, 1.0, half), np.full(half, 1.5), rng.uniform(0.5, 1.1, half)]
    wall = np.c_[
        rng.uniform(-0.2, 0.5, n_tracks - half),
        np.full(n_tracks - half, 1.6),
        rng.uniform(0.5, 1.1, n_tracks - half),
    ]
    dynamic = np.r_[np.ones(half, bool), np.zeros(n_tracks - half, bool)]

    def theta(f):  # door opening angle, 0 before the segment, 60° at its end
        return math.radians(60.0) * np.clip((f - SEG_START) / (SEG_CLOSE - 1 - SEG_START), 0.0, 1.0)

    def points(f):
        R = so3_exp(DOOR_A * theta(f))
        return np.r_[(door0 - DOOR_O) @ R.T + DOOR_O, wall]

    T_all = np.stack([_T_wc(f) for f in range(n)])
    gt = GroundTruth(
        T_wc=T_all,
        axes={"door": GtAxis("door", DOOR_O, DOOR_A, REVOLUTE, "EASY")},
        segments=[GtSegment(SEG_START + 1, SEG_CLOSE - 2, "door")],
    )
    frames, outs = [], []
    window, hand_hist = 6, []
    p_hist, f_hist = [], []
    seg_open = False
    for f in range(n):
        rgb = _image(rng, W, H)
        depth = np.full((H, W), 1.5, np.float32)
        depth[: H // 8] = np.nan  # invalid depth must not break the cloud
        T = None if f == 70 else T_all[f]  # one frame without a pose
        hand = np.zeros((H, W), bool)
        d_t = SEG_START <= f < SEG_CLOSE - 5
        if d_t:
            hand[H // 3 : H // 2, W // 2 : W // 2 + W // 6] = True
        hand_hist.append(float(d_t))
        avg = float(np.mean(hand_hist[-window:]))
        frame = Frame(f, 1_700_000_000.0 + f / 15.0, rgb, depth, K, T, hand)
        front = dict(  # the front-end's fields, then the back-end's
            frame=f,
            timestamp=frame.timestamp,
            hand_mask=hand,
            hand_raw=float(d_t),
            hand_avg=avg,
            hand_threshold=0.5,
            used_for_estimation=T is not None,
            timings_ms={"hands": 1.0 + 0.1 * (f % 3), "tracking": 4.0},
        )
        events, back = [], dict(ms=2.0)
        if f == SEG_OPEN:
            seg_open = True
            events.append(SegmentEvent("opened", 0, SEG_START))
        if seg_open:
            front["segment_id"] = 0
            p = points(f)
            uv, z = _project(K, T_all[f], p)
            vis = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
            front.update(tracks_uv=uv, tracks_visible=vis, tracks_dynamic=dynamic, track_ids=np.arange(n_tracks))
            p_hist.append(p + rng.normal(0, 0.003, p.shape))
            f_hist.append(f)
            if (f - SEG_OPEN) % 8 == 7 and f != SEG_CLOSE:  # a chunk: world tracks and a new estimate
                front["world"] = WorldTracks(
                    0,
                    np.array(f_hist),
                    np.stack(p_hist),
                    np.ones((len(f_hist), n_tracks), bool),
                    np.arange(n_tracks),
                    dynamic,
                )
                # Converging: the error shrinks with every update.
                err = 0.4 * 0.6 ** ((f - SEG_OPEN) // 8)
                axis = DOOR_A + err * np.array([1.0, 0.5, 0.0])
                axis /= np.linalg.norm(axis)
                origin = DOOR_O + err * np.array([0.2, -0.1, 0.0])
                back["estimate"] = JointEstimate(
                    REVOLUTE,
                    axis,
                    origin,
                    np.r_[axis, -np.cross(axis, origin)],
                    np.array([theta(g) for g in f_hist]),
                    axis_sigma_deg=20.0 * err + 1.0,
                    num_tracks=half,
                    frame=f,
                )
        if f == SEG_CLOSE:
            seg_open = False
            events.append(SegmentEvent("closed", 0, SEG_START, SEG_CLOSE - 1))
            closed = WorldTracks(
                0,
                np.array(f_hist),
                np.stack(p_hist),
                np.ones((len(f_hist), n_tracks), bool),
                np.arange(n_tracks),
                dynamic,
            )
            j = JointEstimate(
                REVOLUTE,
                DOOR_A.copy(),
                DOOR_O.copy(),
                np.r_[DOOR_A, -np.cross(DOOR_A, DOOR_O)],
                np.array([theta(g) for g in f_hist]),
                axis_sigma_deg=0.8,
                num_tracks=half,
                frame=f,
            )
            back["results"] = (ArticulationResult(0, (SEG_START, SEG_CLOSE - 1), j, "ok", 0, half, SEG_OPEN + 7),)
            front["closed_tracks"] = closed
        if f == 66:
            events.append(SegmentEvent("opened", 1, 62))
        if f == 72:
            events.append(SegmentEvent("discarded", 1, 62, 71, "shorter than T_min"))
        frames.append(frame)
        outs.append(StepOutput(FrontEndOutput(**front, events=tuple(events)), BackEndOutput(**back)))
    return FakeSource(frames, gt), list(zip(frames, outs, strict=True))


def run_sink(spec: str, source, pairs, cfg: VizConfig | None = None) -> None:
    sink = open_sink(spec, cfg or VizConfig(), recording_name="test")
    assert isinstance(sink, RerunSink)
    sink.start(source)
    for frame, out in pairs:
        if frame.T_wc is None:
            sink.warn(f"frame {frame.index}: no pose", frame.index)
        sink.log(frame, out)
    sink.close()


# -- reading a recording back -----------------------------------------------------------------------


def read_rrd(path: Path) -> dict[str, list[dict]]:
    """entity path → rows, each {column: value} with the `frame` time when the row has one."""
    from rerun.chunk import RrdReader

    rows: dict[str, list[dict]] = defaultdict(list)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        cols = [c for c in batch.schema.names if c not in ("log_time", "time", "rerun.controls.RowId")]
        table = {c: batch.column(c).to_pylist() for c in cols}
        for i in range(chunk.num_rows):
            rows[chunk.entity_path.lstrip("/")].append({c: table[c][i] for c in cols})
    return rows


def scalar_series(rows: list[dict]) -> list[tuple[int, float]]:
    out = []
    for r in rows:
        v = r.get("Scalars:scalars")
        if v and r.get("frame") is not None:
            out.append((int(r["frame"]), float(v[0])))
    return sorted(out)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "fake.rrd"
    source, pairs = fake_sequence()
    run_sink(f"save:{path}", source, pairs, VizConfig(image_every=2, depth_every=5, points_every=5))
    return path, read_rrd(path), pairs


# -- tests ------------------------------------------------------------------------------------------


def test_recording_verifies_with_rerun_cli(recording):
    path, _, _ = recording
    res = subprocess.run(
        [*RERUN, "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "RERUN_ANALYTICS": "0"},
    )
    assert res.returncode == 0, res.stderr
    printed = subprocess.run(
        [*RERUN, "rrd", "print", "--verbose", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "RERUN_ANALYTICS": "0"},
    )
    assert printed.returncode == 0, printed.stderr
    for entity in (
        "/world/camera",
        "/plots/estimate/theta_err_deg",
        "/world/articulations/0/axis",
        "/log/events",
    ):
        assert entity in printed.stdout


def test_issue_entities_exist(recording):
    _, rows, _ = recording
    required = [
        bp.CAMERA,
        bp.RGB,
        bp.DEPTH,
        bp.HAND,
        bp.TRACKS_2D,
        bp.TRAILS_2D,
        bp.CLOUD,
        bp.TRACKS_3D,
        bp.TRAILS_3D,
        bp.TRAJECTORY_GT,
        "world/articulations/0/axis",
        "world/articulations/0/origin",
        "world/articulations/0/frames",
        "world/articulations/0/points",
        "world/articulations/0/gt_axis",
        "world/articulations/0/path",
        "plots/hand/raw",
        "plots/hand/avg",
        "plots/hand/threshold",
        "plots/segments/open",
        "plots/segments/gt",
        "plots/estimate/axis_change_deg",
        "plots/estimate/sigma_deg",
        "plots/estimate/theta_err_deg",
        "plots/estimate/d_m",
        "plots/timing/hands",
        "plots/timing/tracking",
        "plots/timing/rerun",
        bp.EVENTS,
    ]
    missing = [e for e in required if e not in rows]
    assert not missing, f"missing entities: {missing}"
    camera_cols = {c for r in rows[bp.CAMERA] for c, v in r.items() if v is not None}
    assert any(c.startswith("Pinhole:") for c in camera_cols)
    assert any(c.startswith("Transform3D:") for c in camera_cols)
    # The timelines: `frame` on per-frame data, `time` (the sensor clock) alongside it.
    from rerun.chunk import RrdReader

    timelines = {
        t
        for c in RrdReader(recording[0]).stream()
        if c.entity_path == "/plots/hand/raw"
        for t in c.timeline_names
    }
    assert {"frame", "time"} <= timelines


def test_convergence_is_logged(recording):
    _, rows, pairs = recording
    updates = [f.index for f, o in pairs if o.estimate is not None]
    finals = [f.index for f, o in pairs if o.results]
    assert len(updates) >= 5 and len(finals) == 1
    for name in ("sigma_deg", "theta_err_deg", "d_m"):
        series = scalar_series(rows[f"plots/estimate/{name}"])
        assert [f for f, _ in series] == updates + finals, name  # every live update, then the final result
    err = [v for _, v in scalar_series(rows["plots/estimate/theta_err_deg"])]
    # The fake estimate's axis error shrinks as 0.6^k, and the final result is exact: θ_err follows it down.
    assert err[0] > 10.0 and err[-1] < 1e-3 and all(a > b for a, b in zip(err, err[1:], strict=False))
    change = scalar_series(rows["plots/estimate/axis_change_deg"])
    assert len(change) == len(updates) - 1


def test_rates_follow_the_viz_config(recording):
    _, rows, pairs = recording
    n = len(pairs)
    frames = lambda e: sorted({int(r["frame"]) for r in rows[e] if r.get("frame") is not None})  # noqa: E731
    assert frames(bp.RGB) == list(range(0, n, 2))
    assert frames(bp.DEPTH) == list(range(0, n, 5))
    assert frames(bp.CLOUD) == [f for f in range(0, n, 5) if f != 70]  # no cloud without a pose
    assert len(scalar_series(rows["plots/hand/raw"])) == n


def test_events_are_logged(recording):
    _, rows, _ = recording
    text = lambda r: (r.get("TextLog:text") or [""])[0]  # noqa: E731
    joined = "\n".join(text(r) for r in rows[bp.EVENTS])
    for needle in (
        "segment 0 opened",
        "segment 0 closed",
        "segment 1 discarded",
        "joint estimated",
        "first estimate",
        "no pose",
    ):
        assert needle in joined, needle
    levels = [r["TextLog:level"] for r in rows[bp.EVENTS] if "discarded" in text(r)]
    assert levels == [["WARN"]]


def test_discarded_segment_is_cleared(recording):
    _, rows, _ = recording
    for part in ("axis", "frames", "points", "gt_axis"):
        clears = [
            r
            for r in rows[f"world/articulations/1/{part}"]
            if any(c.startswith("Clear:") and v is not None for c, v in r.items())
        ]
        assert [int(r["frame"]) for r in clears] == [72]


def test_tracks_coloured_dynamic_vs_static(recording):
    _, rows, pairs = recording
    f, out = next((f, o.front) for f, o in pairs if o.front.tracks_uv is not None and o.front.tracks_visible.all())
    row = next(r for r in rows[bp.TRACKS_2D] if r.get("frame") == f.index and r.get("Points2D:colors"))
    colours = np.array(row["Points2D:colors"], dtype=np.uint32)
    assert len(set(colours[out.tracks_dynamic].tolist())) == 1
    assert set(colours[out.tracks_dynamic].tolist()).isdisjoint(colours[~out.tracks_dynamic].tolist())


def test_estimated_trajectory_logged_only_when_it_differs_from_gt(tmp_path):
    source, pairs = fake_sequence(n=40)
    path = tmp_path / "gt.rrd"
    run_sink(f"save:{path}", source, pairs)
    assert bp.TRAJECTORY_EST not in read_rrd(path)
    # Estimated poses: drift off the ground truth, so both paths are drawn.
    drifted = []
    for frame, out in pairs:
        T = frame.T_wc.copy()
        T[:3, 3] += [0.0, 0.001 * frame.index, 0.0]
        drifted.append((frame.with_pose(T), out))
    path2 = tmp_path / "est.rrd"
    run_sink(f"save:{path2}", source, drifted)
    rows = read_rrd(path2)
    assert bp.TRAJECTORY_EST in rows and bp.TRAJECTORY_GT in rows


def test_joint_motion_known_answers():
    rev = JointEstimate(REVOLUTE, np.array([0.0, 0, 1]), np.array([1.0, 0, 0]), np.zeros(6), np.zeros(1))
    R, t = joint_motion(rev, math.pi / 2)
    assert R @ np.array([2.0, 0, 0]) + t == pytest.approx([1.0, 1.0, 0.0])
    assert R @ np.array([1.0, 0, 3]) + t == pytest.approx([1.0, 0.0, 3.0])  # points on the axis stay
    pri = JointEstimate("prismatic", np.array([0.0, 1, 0]), np.zeros(3), np.zeros(6), np.zeros(1))
    R, t = joint_motion(pri, 0.25)
    assert R @ np.array([1.0, 2, 3]) + t == pytest.approx([1.0, 2.25, 3.0])


def _dedup(strip: np.ndarray) -> np.ndarray:
    keep = np.r_[True, np.any(strip[1:] != strip[:-1], axis=1)]
    return strip[keep]


@given(st.integers(1, 12), st.integers(1, 8), st.integers(0, 2**31 - 1))
def test_padded_strips_draw_exactly_the_valid_points(T, N, seed):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(T, N, 3))  # distinct almost surely, so repeats come from padding only
    ok = rng.random((T, N)) < 0.6
    strips, cols = padded_strips(p, ok)
    assert list(cols) == [n for n in range(N) if ok[:, n].sum() >= 2]
    assert strips.shape == (len(cols), T, 3)
    for strip, n in zip(strips, cols, strict=True):
        np.testing.assert_array_equal(_dedup(strip), p[ok[:, n], n])


def test_2d_trails_end_where_the_track_was_lost():
    trails = Trails2D(4)
    ids = np.array([7, 9])
    for t, vis in enumerate([(True, True), (True, False), (True, True), (True, True), (True, True)]):
        trails.push(ids, np.array([[t, 0.0], [t, 1.0]]), np.array(vis))
    strips, cols = trails.strips()
    by_col = dict(zip(cols.tolist(), strips, strict=True))
    np.testing.assert_array_equal(_dedup(by_col[0])[:, 0], [1, 2, 3, 4])  # the last 4 frames
    np.testing.assert_array_equal(_dedup(by_col[1])[:, 0], [2, 3, 4])  # since it came back at frame 2
    trails.push(np.array([9, 11]), np.array([[5, 1.0], [5, 2.0]]), np.array([True, True]))
    strips, cols = trails.strips()
    assert cols.tolist() == [1]  # 7 lost now; 11 has one point, no trail yet


@pytest.mark.parametrize(
    "spec, mode, opts",
    [
        ("none", "none", {}),
        ("spawn", "spawn", {}),
        ("save:out/a b.rrd", "save", {"path": "out/a b.rrd"}),
        ("connect", "connect", {"url": "rerun+http://127.0.0.1:9876/proxy"}),
        ("connect:9000", "connect", {"url": "rerun+http://127.0.0.1:9000/proxy"}),
        ("connect:10.0.0.2:9000", "connect", {"url": "rerun+http://10.0.0.2:9000/proxy"}),
        ("connect:rerun+http://h:1/proxy", "connect", {"url": "rerun+http://h:1/proxy"}),
        ("serve", "serve", {"bind": "127.0.0.1", "web_port": 9090}),
        ("serve:0.0.0.0", "serve", {"bind": "0.0.0.0", "web_port": 9090}),
        ("serve:8080", "serve", {"bind": "127.0.0.1", "web_port": 8080}),
        ("serve:0.0.0.0:8080", "serve", {"bind": "0.0.0.0", "web_port": 8080}),
        ("serve:[::1]:8080", "serve", {"bind": "::1", "web_port": 8080}),
    ],
)
def test_parse_sink_spec(spec, mode, opts):
    assert parse_sink_spec(spec) == (mode, opts)


@pytest.mark.parametrize(
    "spec",
    [
        "nonsense",
        "save",
        "save:",
        "spawn:x",
        "none:1",
        "connect:host:99999",
        "serve:1.2.3.4:port",
        "serve:::1",
        "serve:0",
    ],
)
def test_parse_sink_spec_rejects(spec):
    with pytest.raises(ConfigError, match="--rerun"):
        parse_sink_spec(spec)


@given(st.integers(1, 65535), st.sampled_from(["127.0.0.1", "0.0.0.0", "localhost", "example.org"]))
def test_parse_serve_host_port_roundtrip(port, host):
    assert parse_sink_spec(f"serve:{host}:{port}") == ("serve", {"bind": host, "web_port": port})
    mode, opts = parse_sink_spec(f"connect:{host}:{port}")
    assert opts["url"] == f"rerun+http://{host}:{port}/proxy"


def test_none_is_the_null_sink():
    assert isinstance(open_sink("none", VizConfig()), NullSink)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listen_addresses(port: int) -> set[str]:
    """Local addresses listening on `port`, read from /proc/net/tcp{,6} (state 0A = LISTEN)."""
    found = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(name):
            continue
        for line in Path(name).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:
                found.add(addr)
    return found


@pytest.mark.skipif(not os.path.exists("/proc/net/tcp"), reason="needs Linux /proc/net/tcp")
def test_serve_binds_to_localhost_by_default():
    web, grpc = _free_port(), _free_port()
    source, pairs = fake_sequence(n=12, size=(64, 48))
    sink = open_sink(f"serve:{web}", VizConfig(), grpc_port=grpc, wait_on_close=False)
    try:
        assert _listen_addresses(web) == {"0100007F"}  # 127.0.0.1 only, nothing on 0.0.0.0
        assert _listen_addresses(grpc) == {"0100007F"}
        sink.start(source)
        for frame, out in pairs:
            sink.log(frame, out)
    finally:
        sink.close()
    assert sink.server.poll() is not None  # the server process is gone after close


def test_measure_log_cost_saves_every_pair_to_the_file_it_names(tmp_path):
    source, pairs = fake_sequence(n=20, size=(64, 48))
    path = tmp_path / "cost.rrd"
    cost = measure_log_cost(pairs, path, VizConfig(), fps=15.0, source=source)
    assert cost.frames == 20 and cost.frame_period_ms == pytest.approx(1000 / 15)
    assert cost.file_mb * 2**20 == path.stat().st_size > 0
    assert 0 < cost.log_ms_median <= cost.log_ms_p95 and cost.fraction > 0
    rgb = read_rrd(path)[bp.RGB]
    assert sorted(r["frame"] for r in rgb if r.get("frame") is not None) == [f.index for f, _ in pairs]


class _TimedSink:
    """A sink whose work is a known CPU time on a fake clock: `log_ms` wall per frame, `cpu_ms` per
    frame in background threads, `close_ms` for the final flush, and a file of `mb` MiB."""

    def __init__(self, path, clock, log_ms, cpu_ms, close_ms, mb):
        self.path, self.clock, self.cpu_ms, self.close_ms, self.mb = path, clock, cpu_ms, close_ms, mb
        self.log_ms, self._wall, self.started, self.logged = [], list(log_ms), None, 0

    def start(self, source):
        self.started = source

    def log(self, frame, out):
        self.log_ms.append(self._wall[self.logged])
        self.clock[0] += self.cpu_ms / 1e3
        self.logged += 1

    def close(self):
        self.clock[0] += self.close_ms / 1e3
        Path(self.path).write_bytes(b"\0" * int(self.mb * 2**20))


@pytest.mark.parametrize("log_ms, cpu_ms, close_ms, wall, fraction", [
    # CPU per frame (20 + 40/4 = 30 ms, the final flush included) of the 66.7 ms frame period
    ([10.0, 10.0, 10.0, 30.0], 20.0, 40.0, (15.0, 10.0, 27.0), 0.45),
    # the wall time inside log() (mean 60 ms) is the larger
    ([50.0, 50.0, 50.0, 90.0], 5.0, 0.0, (60.0, 50.0, 84.0), 0.9),
])
def test_measure_log_cost_holds_the_larger_of_wall_and_cpu_against_the_frame_period(
        tmp_path, monkeypatch, log_ms, cpu_ms, close_ms, wall, fraction):
    import types

    import streamer.bench.sink_cost as rs
    import streamer.sinks

    clock = [100.0]
    sinks = []

    def fake_open_sink(spec, cfg, **kw):
        assert spec == f"save:{tmp_path / 'cost.rrd'}"
        sinks.append(_TimedSink(spec.removeprefix("save:"), clock, log_ms, cpu_ms, close_ms, mb=1.5))
        return sinks[-1]

    monkeypatch.setattr(streamer.sinks, "open_sink", fake_open_sink)
    monkeypatch.setattr(rs, "time", types.SimpleNamespace(process_time=lambda: clock[0]))
    source, pairs = fake_sequence(n=4, size=(32, 24))
    cost = measure_log_cost(iter(pairs), tmp_path / "cost.rrd", VizConfig(), fps=15.0, source=source)
    assert sinks[0].started is source and sinks[0].logged == 4
    assert cost.frames == 4 and cost.file_mb == pytest.approx(1.5)
    assert (cost.log_ms_mean, cost.log_ms_median, cost.log_ms_p95) == pytest.approx(wall)
    assert cost.cpu_ms_per_frame == pytest.approx(cpu_ms + close_ms / 4)
    assert cost.fraction == pytest.approx(fraction)


# -- the real pipeline through the CLI --------------------------------------------------------------


@pytest.mark.slow
def test_cli_run_saves_a_recording_of_a_generated_sequence(tmp_path):
    """`artistream run SEQ --rerun save:X.rrd` on a synthetic sequence: the file verifies, the issue's
    entities are there, and the live estimate is logged at many frames (the convergence curve)."""
    from streamer.synth import generate

    seq = generate(tmp_path / "kitchen_rr", scene="kitchen", frames=150, size=(320, 240), seed=1,
                   progress=False)
    rrd = tmp_path / "run.rrd"
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    cmd = [sys.executable, "-m", "streamer.cli", "-q", "run", str(seq), "--rerun", f"save:{rrd}"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, stdin=subprocess.DEVNULL)
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"rerun {rrd}" in res.stderr  # how to open it
    verify = subprocess.run([*RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120,
                            env=env)
    assert verify.returncode == 0, verify.stderr
    rows = read_rrd(rrd)
    for entity in (bp.CAMERA, bp.RGB, bp.DEPTH, bp.HAND, bp.TRACKS_2D, bp.TRAILS_2D, bp.CLOUD, bp.TRACKS_3D,
                   bp.TRAJECTORY_GT, "plots/hand/raw", "plots/hand/avg", "plots/segments/open",
                   "plots/segments/gt", "plots/estimate/sigma_deg", "plots/estimate/theta_err_deg",
                   "world/articulations/0/axis", "world/articulations/0/gt_axis", bp.EVENTS):
        assert entity in rows, entity
    assert any(k.startswith("plots/timing/") for k in rows)
    n = len(scalar_series(rows["plots/hand/raw"]))
    assert n == 150
    theta_err = scalar_series(rows["plots/estimate/theta_err_deg"])
    assert len({f for f, _ in theta_err}) >= 4, theta_err  # updated per chunk while the door moves
    assert all(0.0 <= v <= 90.0 for _, v in theta_err)


def test_depth_and_cloud_can_be_switched_off(tmp_path):
    from streamer.config import load_config

    cfg = load_config(overrides=["viz.depth_every=0", "viz.points_every=0", "viz.trail=0"]).viz
    source, pairs = fake_sequence(n=24, size=(64, 48))
    path = tmp_path / "off.rrd"
    run_sink(f"save:{path}", source, pairs, cfg)
    rows = read_rrd(path)
    assert bp.RGB in rows
    assert bp.DEPTH not in rows and bp.CLOUD not in rows and bp.TRAILS_2D not in rows


# -- the sequence's reconstruction ----------------------------------------------------------------


def _box_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    V = np.array([[x, y, z] for x in (0.0, 1) for y in (0.0, 2) for z in (0.0, 0.5)])
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, F, np.full((8, 3), 200, np.uint8)


@pytest.mark.parametrize("kind", ["mesh", "cloud"])
def test_scene_model_logged_once_as_static_world(tmp_path, kind):
    import open3d as o3d

    from streamer.synth.writer import write_ply

    V, F, C = _box_mesh()
    ply = tmp_path / ("compressed_mesh.ply" if kind == "mesh" else "compressed_point_cloud.ply")
    if kind == "mesh":
        write_ply(ply, V, F, C)
    else:
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(V))
        cloud.colors = o3d.utility.Vector3dVector(C / 255.0)
        o3d.io.write_point_cloud(str(ply), cloud)
    source, pairs = fake_sequence(n=12)
    source.scene_model = ply
    run_sink(f"save:{tmp_path / 'a.rrd'}", source, pairs)
    rows = read_rrd(tmp_path / "a.rrd")[bp.SCENE]
    assert len(rows) == 1 and rows[0].get("frame") is None  # static: no time
    if kind == "mesh":
        assert np.array(rows[0]["Mesh3D:vertex_positions"]) == pytest.approx(V)
        assert np.array(rows[0]["Mesh3D:triangle_indices"]).tolist() == F.tolist()
    else:
        assert np.array(rows[0]["Points3D:positions"]) == pytest.approx(V)
    run_sink(f"save:{tmp_path / 'b.rrd'}", source, pairs, VizConfig(scene_mesh=False))
    assert bp.SCENE not in read_rrd(tmp_path / "b.rrd")
