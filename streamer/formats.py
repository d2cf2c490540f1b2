"""Trajectory and calibration file formats (docs/formats.md): TUM, Arti4D odometry CSV, DROID-SLAM CSV,
ROS CameraInfo dumps and the Azure calibration JSON. Poses are 4x4 homogeneous matrices."""

from __future__ import annotations

import csv
import io
import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from streamer.errors import InputError

log = logging.getLogger(__name__)

NS = 1e-9


# --- text files: every reader goes through these -------------------------------------------------

def read_text(path, what: str = "") -> str:
    """The text of a UTF-8 file (a leading byte-order mark is dropped); InputError naming the file when
    it cannot be read or is not UTF-8 text. `path` may also be an importlib Traversable; `what` names
    the kind of file in the message ("config file")."""
    path = Path(path) if isinstance(path, str) else path
    try:
        data = path.read_bytes()
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or e
        raise InputError(f"{path}: cannot read{' ' + what if what else ''} ({reason})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise InputError(f"{path}: not UTF-8 text (byte 0x{data[e.start]:02x} on line {line})") from None


def parse_yaml(text: str, where) -> Any:
    """`yaml.safe_load`, with every failure an InputError in one line: '<where>: not valid YAML (line L,
    column C: problem)'."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark, problem = getattr(e, "problem_mark", None), getattr(e, "problem", None)
        if mark is None or problem is None:
            detail = " ".join(str(e).split())
        else:
            context = getattr(e, "context", None)
            detail = f"line {mark.line + 1}, column {mark.column + 1}: {problem}" + (f", {context}" if context else "")
        raise InputError(f"{where}: not valid YAML ({detail})") from None
    except Exception as e:  # PyYAML lets others through: ValueError (an impossible date), IndexError (`!!float`), ...
        raise InputError(f"{where}: not valid YAML (cannot construct a value: {e!r})") from None


def read_yaml(path) -> Any:
    return parse_yaml(read_text(path), path)


# --- quaternions and poses -----------------------------------------------------------------------

def pose_from_xyz_quat(xyz, q_xyzw, where: str = "") -> np.ndarray:
    """T from a translation and a scalar-last quaternion; rejects NaN and (near) zero-norm quaternions."""
    xyz, q = np.asarray(xyz, float), np.asarray(q_xyzw, float)
    if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(q))):
        raise InputError(f"{where}pose has a non-finite value")
    with np.errstate(over="ignore"):
        norm = np.linalg.norm(q)
    if norm < 1e-6:
        raise InputError(f"{where}quaternion has zero norm")
    if not np.isfinite(norm):
        raise InputError(f"{where}quaternion is too large")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q / norm).as_matrix()
    T[:3, 3] = xyz
    return T


def xyz_quat_from_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(xyz, scalar-last quaternion) with qw >= 0."""
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return T[:3, 3].copy(), q if q[3] >= 0 else -q


def rot_z_180() -> np.ndarray:
    """Rz(180°): Arti4D stores its images rotated by 180° (`flipped: true`)."""
    return np.diag([-1.0, -1.0, 1.0, 1.0])


# --- trajectories --------------------------------------------------------------------------------

@dataclass
class Trajectory:
    """Timestamped poses, sorted by time. `T[i]` is the pose at `timestamps[i]` (seconds)."""

    timestamps: np.ndarray  # (N,)
    T: np.ndarray  # (N, 4, 4)
    source: str = ""
    maps: np.ndarray | None = None  # (N,) int: the map each pose is in (odometry that restarted), None: one

    def __len__(self) -> int:
        return len(self.timestamps)

    def nearest(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Index of the pose nearest in time to each t, and the absolute time difference."""
        t = np.atleast_1d(np.asarray(t, float))
        if len(self) == 0:
            return np.full(t.shape, -1), np.full(t.shape, np.inf)
        hi = np.clip(np.searchsorted(self.timestamps, t), 1, len(self) - 1) if len(self) > 1 else np.zeros(t.shape, int)
        lo = np.maximum(hi - 1, 0)
        pick = np.where(np.abs(self.timestamps[lo] - t) <= np.abs(self.timestamps[hi] - t), lo, hi)
        return pick, np.abs(self.timestamps[pick] - t)

    def associate(self, t: np.ndarray, tolerance: float, what: str = "frame") -> np.ndarray:
        """Poses for times t, (N,4,4) with NaN where the nearest pose is further than `tolerance` s."""
        idx, dt = self.nearest(t)
        out = np.full((len(idx), 4, 4), np.nan)
        ok = dt <= tolerance
        out[ok] = self.T[idx[ok]]
        if (~ok).any():
            log.warning("%s: %d of %d %ss have no pose within %.0f ms (largest gap %.3f s); they are "
                        "shown but not used for estimation", self.source, (~ok).sum(), len(t), what,
                        tolerance * 1e3, dt.max())
        return out


def _clean(timestamps: list[float], poses: list[np.ndarray], source: str, maps: list[int] | None = None) -> Trajectory:
    """Sort by time and drop duplicates (keeping the first); warn when the file was not monotonic."""
    t = np.asarray(timestamps, float)
    T = np.asarray(poses, float).reshape(-1, 4, 4)
    m = np.zeros(len(t), int) if maps is None else np.asarray(maps, int)
    if len(t) and np.any(np.diff(t) < 0):
        log.warning("%s: timestamps are not monotonic; sorting them", source)
    order = np.argsort(t, kind="stable")
    t, T, m = t[order], T[order], m[order]
    keep = np.concatenate([[True], np.diff(t) > 0]) if len(t) else np.zeros(0, bool)
    if (~keep).any():
        log.warning("%s: %d duplicate timestamps dropped", source, (~keep).sum())
    return Trajectory(t[keep], T[keep], source, None if maps is None else m[keep])


def _rows(text: str) -> list[tuple[int, list[str]]]:
    return [(n, line.replace(",", " ").split()) for n, line in enumerate(text.splitlines(), 1)
            if line.strip() and not line.lstrip().startswith("#")]


def _parse_pose_rows(path: Path, rows, parse) -> Trajectory:
    """Apply `parse(fields) -> (t, T)` or `(t, T, map)` to each row; a row with a NaN or a zero
    quaternion is dropped with a warning (a gap), a row that is not numbers stops with the file and line."""
    ts, Ts, maps, bad = [], [], [], 0
    for n, fields in rows:
        try:
            values = [float(x) for x in fields]
        except ValueError:
            raise InputError(f"{path}:{n}: expected numbers, got {' '.join(fields)!r}") from None
        try:
            t, T, *m = parse(values)
            if not np.isfinite(t):
                raise InputError(f"timestamp {t} is not finite")
        except InputError as e:
            bad += 1
            if bad <= 3:
                log.warning("%s:%d: %s; pose dropped", path, n, e)
            continue
        ts.append(t)
        Ts.append(T)
        maps.append(int(m[0]) if m else 0)
    if not ts:
        raise InputError(f"{path}: no valid pose")
    return _clean(ts, Ts, str(path), maps if any(maps) else None)


_MAP_COMMENT = re.compile(r"^\s*#\s*map\s+(\d+)\s*$")


def read_tum(path: str | Path) -> Trajectory:
    """TUM RGB-D trajectory: `timestamp tx ty tz qx qy qz qw` per line, '#' comments. A comment
    `# map M` (written by `write_tum` for odometry that restarted) puts the rows after it in map M."""
    path = Path(path)
    text = read_text(path)
    rows = _rows(text)
    for n, fields in rows:
        if len(fields) != 8:
            raise InputError(f"{path}:{n}: expected 8 values 'timestamp tx ty tz qx qy qz qw', got {len(fields)}")
    starts = [(n, m.group(1)) for n, line in enumerate(text.splitlines(), 1) if (m := _MAP_COMMENT.match(line))]
    for n, digits in starts:
        if len(digits) > 9:
            raise InputError(f"{path}:{n}: '# map M' with M of {len(digits)} digits (at most 9)")
    starts = [(n, int(digits)) for n, digits in starts]
    if starts:
        lines = [n for n, _ in starts]
        in_map = [starts[i - 1][1] if i else 0 for i in np.searchsorted(lines, [n for n, _ in rows])]
        rows = [(n, [*fields, str(m)]) for (n, fields), m in zip(rows, in_map, strict=True)]
    return _parse_pose_rows(path, rows, lambda v: (v[0], pose_from_xyz_quat(v[1:4], v[4:8]), *v[8:]))


def write_tum(path: str | Path, timestamps: np.ndarray, T: np.ndarray, maps: np.ndarray | None = None) -> None:
    """One line per known pose (rows with NaN are left out). With `maps` (N,), a `# map M` comment
    starts each run of rows in map M once any pose is outside map 0 (TUM readers skip comments)."""
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    known = np.isfinite(np.asarray(T, float).reshape(len(T), -1)).all(axis=1)
    tag = maps is not None and bool(np.any(np.asarray(maps)[known] != 0))
    current = None
    for i, (t, pose) in enumerate(zip(timestamps, T, strict=True)):
        if not known[i]:
            continue
        if tag and maps[i] != current:
            current = int(maps[i])
            lines.append(f"# map {current}")
        xyz, q = xyz_quat_from_pose(pose)
        lines.append(f"{t:.9f} " + " ".join(f"{x:.6f}" for x in xyz) + " " + " ".join(f"{x:.9f}" for x in q))
    Path(path).write_text("\n".join(lines) + "\n")


def _seconds(t: float) -> float:
    """Arti4D writes nanoseconds; accept seconds too."""
    return t * NS if t > 1e12 else t


def _csv_rows(path: Path, columns: list[str]) -> list[tuple[int, list[str]]]:
    reader = csv.reader(io.StringIO(read_text(path), newline=""))
    try:
        header = [h.strip().lstrip("#").strip() for h in next(reader, [])]
        missing = [c for c in columns if c not in header]
        if missing:
            raise InputError(f"{path}: header lacks column(s) {', '.join(missing)} "
                             f"(expected {','.join(columns)})")
        cols = [header.index(c) for c in columns]
        return [(reader.line_num, [row[c] for c in cols]) for row in reader if row and len(row) >= len(header)]
    except csv.Error as e:
        raise InputError(f"{path}:{reader.line_num}: not valid CSV ({e})") from None


ODOM_COLUMNS = ["timestamp", "x", "y", "z", "qx", "qy", "qz", "qw"]


def read_odom_csv(path: str | Path) -> Trajectory:
    """Arti4D `odom/<SEQUENCE>.csv`: `timestamp,x,y,z,qx,qy,qz,qw` (the tracker base in the world)."""
    path = Path(path)
    return _parse_pose_rows(path, _csv_rows(path, ODOM_COLUMNS),
                            lambda v: (_seconds(v[0]), pose_from_xyz_quat(v[1:4], v[4:8])))


def read_droid_csv(path: str | Path, registration: str | Path | np.ndarray | None = None) -> Trajectory:
    """DROID-SLAM `cam_trajectory.csv`. Its quaternion columns are scalar-FIRST (w, x, y, z) despite a
    header that says qx,qy,qz,qw; `registration_matrix.json` (4x4) maps its map frame to the world,
    applied on the left."""
    path = Path(path)

    def parse(v):
        w, x, y, z = v[4:8]
        return _seconds(v[0]), pose_from_xyz_quat(v[1:4], [x, y, z, w])

    traj = _parse_pose_rows(path, _csv_rows(path, ODOM_COLUMNS), parse)
    if registration is not None:
        M = registration if isinstance(registration, np.ndarray) else read_registration(registration)
        traj.T = M @ traj.T
    return traj


def read_registration(path: str | Path) -> np.ndarray:
    path = Path(path)
    data = read_json(path)
    try:
        M = np.asarray(data["transformation_matrix"], float).reshape(4, 4)
    except (KeyError, TypeError, ValueError, OverflowError):
        raise InputError(f"{path}: 'transformation_matrix' must hold 16 numbers") from None
    if not np.all(np.isfinite(M)) or not np.allclose(M[3], [0, 0, 0, 1]):
        raise InputError(f"{path}: 'transformation_matrix' is not a homogeneous transform")
    return M


def read_trajectory(path: str | Path) -> Trajectory:
    """A trajectory file of any supported format, by content: Arti4D CSV, DROID-SLAM CSV (a file named
    cam_trajectory.csv; its registration_matrix.json beside it is applied) or TUM text."""
    path = Path(path)
    if path.suffix == ".csv":
        if path.name == "cam_trajectory.csv":
            reg = path.with_name("registration_matrix.json")
            return read_droid_csv(path, reg if reg.exists() else None)
        return read_odom_csv(path)
    return read_tum(path)


# --- calibration ---------------------------------------------------------------------------------

def read_json(path: Path):
    """The parsed JSON of a file; InputError naming it (and the line) when unreadable or invalid."""
    text = read_text(path)  # its InputError (a ValueError) names the file already
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    except (ValueError, RecursionError) as e:  # an integer of over 4300 digits; nesting too deep
        raise InputError(f"{path}: not valid JSON ({e})") from None


@dataclass
class CameraInfo:
    width: int
    height: int
    K: np.ndarray  # (3, 3)
    D: np.ndarray  # distortion coefficients
    P: np.ndarray | None = None  # (3, 4)


_NUMBERS = re.compile(r"^\(?\[?(.*?)\]?\)?$")


def read_camera_info(path: str | Path) -> CameraInfo:
    """A ROS CameraInfo dump: `key: value` lines; K, D, R, P as `(a, b, ...)`; width, height integers."""
    path = Path(path)
    text = read_text(path)
    fields: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() and not line.startswith((" ", "\t")):
            fields[key.strip()] = value.strip()

    def numbers(key: str, count: int | None) -> np.ndarray:
        if key not in fields:
            raise InputError(f"{path}: missing field '{key}'")
        inner = _NUMBERS.match(fields[key]).group(1)
        try:
            values = np.array([float(x) for x in inner.split(",") if x.strip()])
        except ValueError:
            raise InputError(f"{path}: field '{key}' must be comma-separated numbers, got {fields[key]!r}") from None
        if count is not None and values.size != count:
            raise InputError(f"{path}: field '{key}' must have {count} numbers, got {values.size}")
        if not np.all(np.isfinite(values)):
            raise InputError(f"{path}: field '{key}' has a non-finite number")
        return values

    def integer(key: str) -> int:
        try:
            value = int(fields[key])
        except KeyError:
            raise InputError(f"{path}: missing field '{key}'") from None
        except ValueError:
            raise InputError(f"{path}: field '{key}' must be an integer, got {fields[key]!r}") from None
        if value <= 0:
            raise InputError(f"{path}: field '{key}' must be positive, got {value}")
        return value

    K = numbers("K", 9).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1.0:
        raise InputError(f"{path}: field 'K' is not a pinhole matrix (fx, fy > 0, K[2,2] = 1)")
    D = numbers("D", None) if "D" in fields else np.zeros(5)
    P = numbers("P", 12).reshape(3, 4) if "P" in fields else None
    return CameraInfo(integer("width"), integer("height"), K, D, P)


def _transform(data: dict, key: str, path: Path) -> np.ndarray:
    try:
        r, t = data[key]["rotation"], data[key]["translation"]
        xyz = [float(t[a]) for a in "xyz"]
        q = [float(r[a]) for a in "xyzw"]
    except (KeyError, TypeError, ValueError, OverflowError):
        raise InputError(f"{path}: '{key}' must be {{rotation: {{x,y,z,w}}, translation: {{x,y,z}}}}") from None
    return pose_from_xyz_quat(xyz, q, where=f"{path}: '{key}': ")


@dataclass
class Calibration:
    base_T_depth: np.ndarray
    depth_T_rgb: np.ndarray
    flipped: bool = True

    @property
    def base_T_cam(self) -> np.ndarray:
        """Tracker base → colour camera as used for the images: base_T_depth · depth_T_rgb, then
        Rz(180°) when the images are stored flipped (Arti4D)."""
        T = self.base_T_depth @ self.depth_T_rgb
        return T @ rot_z_180() if self.flipped else T


def read_calibration(path: str | Path) -> Calibration:
    """`azure_tf.json`: `depth_T_rgb`, `base_T_depth`; `flipped` (missing = true, the Arti4D convention)."""
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    flipped = data.get("flipped", True)
    if not isinstance(flipped, bool):
        raise InputError(f"{path}: 'flipped' must be true or false")
    return Calibration(_transform(data, "base_T_depth", path), _transform(data, "depth_T_rgb", path), flipped)



class MaskRecording:
    """Per-frame boolean masks of one size (the exclusion masks `run --record-exclusion` gave the
    odometry, and their cores: `PoseProvider`'s `exclude_core`), kept packed (1 bit a pixel: 38 KB a
    640×480 frame) and saved as a compressed `.npz`: `frames` (N,), `shape` (H, W), `packed`
    (N, ⌈H·W/8⌉) and, when cores were given, `packed_core` alike."""

    def __init__(self):
        self.frames: list[int] = []
        self.packed: list[np.ndarray] = []
        self.packed_core: list[np.ndarray] = []
        self.shape: tuple[int, int] | None = None

    def add(self, index: int, mask: np.ndarray, core: np.ndarray | None = None) -> None:
        mask = np.asarray(mask, bool)
        if self.shape is None:
            self.shape = mask.shape
        elif mask.shape != self.shape:
            raise ValueError(f"mask of frame {index} is {mask.shape}, the recording's {self.shape}")
        self.frames.append(int(index))
        self.packed.append(np.packbits(mask.ravel()))
        # A frame without a core has its whole mask as the core.
        self.packed_core.append(self.packed[-1] if core is None else np.packbits(np.asarray(core, bool).ravel()))

    def save(self, path: str | Path) -> None:
        packed = np.stack(self.packed) if self.packed else np.zeros((0, 0), np.uint8)
        core = np.stack(self.packed_core) if self.packed_core else packed
        np.savez_compressed(path, frames=np.asarray(self.frames, int), shape=np.asarray(self.shape or (0, 0), int),
                            packed=packed, packed_core=core)


def read_masks(path: str | Path, core: bool = False) -> dict[int, np.ndarray]:
    """The masks of a `MaskRecording`, by frame index; with `core`, their cores (the masks themselves in
    a recording made before cores were recorded)."""
    path = Path(path)
    try:
        with np.load(path) as z:
            frames, shape, packed = z["frames"], tuple(int(x) for x in z["shape"]), z["packed"]
            if core and "packed_core" in z:
                packed = z["packed_core"]
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"{path}: not a mask recording of run --record-exclusion ({e})") from None
    n = shape[0] * shape[1]
    return {int(i): np.unpackbits(row, count=n).reshape(shape).astype(bool)
            for i, row in zip(frames, packed, strict=True)}
