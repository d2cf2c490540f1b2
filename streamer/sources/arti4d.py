"""The Arti4D raw layout (docs/formats.md), as the authors' release and loader define it; synthetic sequences
(`artistream synth`) use the same layout and this same code path."""

from __future__ import annotations

import csv
import io
import logging
from pathlib import Path

import numpy as np

from estimator.frame import Frame
from streamer.errors import FrameError, InputError
from streamer.formats import (
    NS,
    Calibration,
    read_calibration,
    read_camera_info,
    read_json,
    read_odom_csv,
    read_text,
    read_yaml,
)
from streamer.sources.base import GroundTruth, GtAxis, GtSegment
from streamer.sources.images import check_shapes, read_depth, read_mask, read_rgb, stamp_of

log = logging.getLogger(__name__)

DEPTH_SCALE = 1000.0  # uint16 millimetres
PAIR_TOLERANCE_S = 0.02  # rgb ↔ depth association
POSE_TOLERANCE_S = 0.05  # frame ↔ odometry association (the tracker runs faster than 15 Hz)


def _stamped_files(folder: Path, pattern: str) -> dict[int, Path]:
    files: dict[int, Path] = {}
    for path in sorted(folder.glob(pattern)):
        stamp = stamp_of(path)
        if stamp is None:
            log.warning("%s: no _<timestamp> at the end of the file name; ignored", path)
        elif stamp in files:
            log.warning("%s: duplicate timestamp %d (also %s); ignored", path, stamp, files[stamp].name)
        else:
            files[stamp] = path
    return files


def find_calibration(seq: Path) -> Path | None:
    """In the sequence (synthetic), else the release's `meta/calibration/azure_tf.json` above it."""
    for folder in [seq, *seq.parents][:4]:
        for candidate in (folder / "azure_tf.json", folder / "meta" / "calibration" / "azure_tf.json"):
            if candidate.is_file():
                return candidate
    return None


SCENE_MODELS = ("compressed_mesh.ply", "compressed_point_cloud.ply")  # the release's TSDF reconstructions


def _find_up(seq: Path, name: str) -> Path | None:
    for folder in [seq, *seq.parents][:3]:
        if (folder / name).is_file():
            return folder / name
    return None


class Arti4DSequence:
    """A `SCENE/SEQUENCE/` directory. Frames decode on demand; nothing per-frame is kept."""

    def __init__(self, path: str | Path, pose_tolerance: float = POSE_TOLERANCE_S):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"{self.path}: sequence directory not found")
        self.name = self.path.name
        for sub in ("rgb", "depth"):
            if not (self.path / sub).is_dir():
                raise InputError(f"{self.path / sub}: missing folder (expected the Arti4D raw layout)")
        self.camera = read_camera_info(self.path / "rgb" / "camera_info.txt")
        self.K = self.camera.K
        self._pair_frames()
        calib = find_calibration(self.path)
        if calib is None:
            log.warning("%s: no azure_tf.json found; camera = tracker base (identity calibration)", self.path)
            self.calibration = Calibration(np.eye(4), np.eye(4), flipped=False)
        else:
            self.calibration = read_calibration(calib)
        # the static scene the viewer shows, in the world of the ground-truth poses
        self.scene_model = next((self.path / n for n in SCENE_MODELS if (self.path / n).is_file()), None)
        axes = self._axes()
        self.gt = GroundTruth(
            T_wc=self._gt_poses(pose_tolerance),
            axes=axes,
            segments=self._cues(axes),
            has_hand_masks=(self.path / "hand_masks").is_dir(),
        )

    # --- frames ----------------------------------------------------------------------------------

    def _pair_frames(self) -> None:
        """Every colour image is a frame; one without a depth image (same timestamp, else the nearest
        within PAIR_TOLERANCE_S) raises FrameError "missing" when read, so it is skipped and counted."""
        rgb = _stamped_files(self.path / "rgb", "*.jpg")
        depth = _stamped_files(self.path / "depth", "*.png")
        if not rgb:
            raise InputError(f"{self.path / 'rgb'}: no *_<timestamp>.jpg images")
        d_stamps = np.array(sorted(depth), dtype=np.int64)
        stamps = sorted(rgb)
        self._depth: list[Path | None] = []
        for stamp in stamps:
            match = depth.get(stamp)
            if match is None and len(d_stamps):
                j = int(np.argmin(np.abs(d_stamps - stamp)))
                if abs(int(d_stamps[j]) - stamp) * NS <= PAIR_TOLERANCE_S:
                    match = depth[int(d_stamps[j])]
            self._depth.append(match)
        unpaired = sum(d is None for d in self._depth)
        if unpaired == len(stamps):
            raise InputError(f"{self.path}: no rgb image has a depth image with the same timestamp")
        if unpaired or len(rgb) != len(depth):
            log.warning("%s: %d rgb and %d depth images; %d colour frames have no depth image within %.0f ms "
                        "(skipped as missing)", self.path, len(rgb), len(depth), unpaired, PAIR_TOLERANCE_S * 1e3)
        self._stamps = np.array(stamps, dtype=np.int64)
        self._rgb = [rgb[s] for s in stamps]
        self.timestamps = self._stamps * NS
        masks = self.path / "hand_masks"
        self._masks = [masks / f"{p.stem}.png" for p in self._rgb] if masks.is_dir() else None

    def __len__(self) -> int:
        return len(self._rgb)

    def __getitem__(self, i: int) -> Frame:
        if not 0 <= i < len(self):
            raise IndexError(i)
        if self._depth[i] is None:
            raise FrameError(f"{self._rgb[i]}: no depth image within {PAIR_TOLERANCE_S * 1e3:.0f} ms in "
                             f"{self.path / 'depth'}", kind="missing")
        rgb = read_rgb(self._rgb[i])
        depth = read_depth(self._depth[i], DEPTH_SCALE)
        check_shapes(self._rgb[i], self._depth[i], rgb, depth, (self.camera.width, self.camera.height))
        mask = None
        if self._masks is not None and self._masks[i].is_file():
            mask = read_mask(self._masks[i], rgb.shape[:2])
        T_wc = self.gt.T_wc[i] if self.gt.T_wc is not None and np.isfinite(self.gt.T_wc[i]).all() else None
        return Frame(i, float(self.timestamps[i]), rgb, depth, self.K, T_wc, mask)

    # --- ground truth ----------------------------------------------------------------------------

    def _gt_poses(self, tolerance: float) -> np.ndarray | None:
        odom = self.path / "odom" / f"{self.name}.csv"
        if not odom.is_file():
            candidates = sorted((self.path / "odom").glob("*.csv")) if (self.path / "odom").is_dir() else []
            if len(candidates) != 1:
                log.warning("%s: no odom/%s.csv; no ground-truth poses", self.path, self.name)
                return None
            odom = candidates[0]
        world_T_base = read_odom_csv(odom).associate(self.timestamps, tolerance)
        return world_T_base @ self.calibration.base_T_cam  # NaN rows stay NaN

    def _axes(self) -> dict[str, GtAxis]:
        path = self.path / f"{self.name}.json"
        if not path.is_file():
            return {}
        data = read_json(path)
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a JSON object {{object: {{position, axis}}}}, "
                             f"got {type(data).__name__}")
        meta = self._metadata()
        axes = {}
        for name, entry in data.items():
            try:
                position = np.asarray(entry["position"], float).reshape(3)
                axis = np.asarray(entry["axis"], float).reshape(3)
            except (KeyError, TypeError, ValueError, OverflowError, IndexError):
                raise InputError(f"{path}: '{name}' needs 'position' and 'axis' of 3 numbers") from None
            with np.errstate(over="ignore"):
                norm = np.linalg.norm(axis)
            if not (np.isfinite(position).all() and np.isfinite(norm) and norm >= 1e-9):
                raise InputError(f"{path}: '{name}' has a non-finite or zero axis")
            kind = entry.get("type")
            if kind is not None and not isinstance(kind, str):
                raise InputError(f"{path}: '{name}': 'type' must be a string (revolute or prismatic), got {kind!r}")
            kind = kind.lower() if kind else meta.get(name, {}).get("type")
            axes[name] = GtAxis(name, position, axis / norm, kind, meta.get(name, {}).get("difficulty"))
        return axes

    def _metadata(self) -> dict[str, dict]:
        """Per-object joint type and difficulty from `metadata.yaml` (sequence dir or release root).
        Any mapping `{object: {type|joint_type: .., difficulty: ..}}` nested anywhere in the file counts."""
        path = _find_up(self.path, "metadata.yaml")
        if path is None:
            return {}
        tree = read_yaml(path)
        found: dict[str, dict] = {}
        seen: set[int] = set()  # YAML aliases can share a node, or make one contain itself

        def walk(node):
            if isinstance(node, dict | list):
                if id(node) in seen:
                    return
                seen.add(id(node))
            if isinstance(node, dict):
                for key, value in node.items():
                    if isinstance(value, dict) and ({"type", "joint_type", "difficulty"} & set(value)):
                        kind = str(value.get("type", value.get("joint_type", ""))).lower() or None
                        diff = value.get("difficulty")
                        found[str(key)] = {"type": kind, "difficulty": str(diff).upper() if diff else None}
                    walk(value)
            elif isinstance(node, list):
                for value in node:
                    walk(value)

        walk(tree)
        return found

    def _cues(self, axes: dict[str, GtAxis]) -> list[GtSegment]:
        path = self.path / "matched_cues.csv"
        if not path.is_file():
            return []
        segments = []
        reader = csv.DictReader(io.StringIO(read_text(path), newline=""))
        try:
            if not reader.fieldnames or not {"CUE_START", "CUE_END"} <= set(reader.fieldnames):
                raise InputError(f"{path}: needs columns CUE_START, CUE_END")
            for row in reader:
                n = reader.line_num
                if None in row.values():  # DictReader fills a short row's missing fields with None
                    raise InputError(f"{path}:{n}: {sum(v is not None for v in row.values())} fields, the header "
                                     f"has {len(reader.fieldnames)}")
                if row.get("VERIFICATION", "VERIFIED").strip() != "VERIFIED":
                    continue
                try:
                    start, end = int(float(row["CUE_START"])), int(float(row["CUE_END"]))
                except (TypeError, ValueError, OverflowError):
                    raise InputError(f"{path}:{n}: CUE_START/CUE_END must be frame indices") from None
                if end < start:
                    raise InputError(f"{path}:{n}: CUE_END {end} is before CUE_START {start}")
                if start < 0 or end >= len(self):
                    raise InputError(f"{path}:{n}: cue {start}-{end} is outside the sequence's frames "
                                     f"0-{len(self) - 1}")
                obj = (row.get("OBJECT") or "").strip() or None
                if obj is not None and axes and obj not in axes:
                    raise InputError(f"{path}:{n}: OBJECT '{obj}' is not in {self.name}.json "
                                     f"({', '.join(sorted(axes))})")
                segments.append(GtSegment(start, end, obj))
        except csv.Error as e:
            raise InputError(f"{path}:{reader.line_num}: not valid CSV ({e})") from None
        return segments
