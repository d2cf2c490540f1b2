"""`artistream odometry SEQ --method kiss-icp|open3d --out PATH`: the camera trajectory estimated by an
odometry provider, written in TUM format (`t x y z qx qy qz qw`, one line per frame with a pose), with
ATE (after SE(3) Umeyama alignment; also as % of the ground-truth path length), ATE-rot (the camera
orientation error after the full-pose alignment that `evaluate` uses to carry axes) and RPE printed when
the sequence has ground-truth poses.

What odometry must not trust (`--exclude`): `hand` (default) masks the hand with the sequence's
ground-truth hand masks when it has them (`hand_masks/`); the moving part is not known here — during
`run` the estimator supplies it — so a large part swinging through the view drags the estimate.
`oracle` also masks the object being operated during its interaction, from the synthetic sequences'
`labels/` and `matched_cues.csv` (an upper bound for what `run` achieves with its own masks);
`none` masks nothing. A path replays the masks that `run --record-exclusion PATH.npz` gave its odometry,
so that the odometry alone reproduces what it did inside `run`.

Odometry that lost track and restarted (Open3D, `odometry.open3d_reset_after`) gives poses in several
maps whose worlds are not registered to each other: the TUM file then marks each run of rows with a
`# map M` comment (read back by `--poses PATH`), and ATE, ATE-rot and RPE are printed per map, each map
aligned on its own frames.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from streamer.cli import add_config_arguments
from streamer.poses.base import Exclusion

log = logging.getLogger("artistream.odometry")


def add_arguments(p) -> None:
    p.add_argument("seq", metavar="SEQ", help="sequence directory (Arti4D raw layout or TUM RGB-D)")
    p.add_argument("--method", choices=("kiss-icp", "open3d"), default="kiss-icp", help="odometry backend")
    p.add_argument("--out", metavar="PATH", required=True, help="trajectory file to write (TUM format)")
    p.add_argument("--start", type=int, default=0, help="first frame")
    p.add_argument("--frames", type=int, default=None, help="process at most N frames")
    p.add_argument("--exclude", default="hand", metavar="hand|oracle|none|PATH.npz",
                   help="pixels odometry ignores: ground-truth hand masks (default); plus the operated "
                   "object from synthetic labels (oracle); nothing; the masks a run gave its odometry "
                   "(run --record-exclusion PATH.npz)")
    add_config_arguments(p)


class RecordedExclusion:
    """The masks a `run --record-exclusion PATH.npz` gave its odometry (the hand and the moving part, as
    the estimator saw them, and their cores), replayed: the odometry alone, on the inputs it
    had inside `run`, in a fraction of the time (no tracking, no back-end). A frame the recording does
    not have gets the frame's own hand mask, as in `run`. The provider gets exactly the masks it had;
    whether it then gives exactly the trajectory it gave depends on the provider: Open3D usually does
    (to rounding), but its multi-threaded sums are not always deterministic, so a replay can part from
    the run at a frame where two alignments are almost equally good."""

    def __init__(self, path: Path):
        from streamer.errors import InputError
        from streamer.formats import read_masks

        if not path.is_file():
            raise InputError(f"--exclude {path}: no such file (expected hand, oracle, none or a mask "
                             "recording of run --record-exclusion)")
        self.masks = read_masks(path)
        self.cores = read_masks(path, core=True)

    def __call__(self, frame) -> Exclusion:
        mask = self.masks.get(frame.index)
        if mask is not None and mask.shape != frame.depth.shape:
            from streamer.errors import InputError

            raise InputError(f"--exclude: the recording's masks are {mask.shape}, the frames {frame.depth.shape}")
        # As in `run`, the provider adds the frame's own hand mask; an empty recorded mask must not drop it.
        # The core is None where the frame has none.
        core = self.cores.get(frame.index)
        return Exclusion(frame.hand_mask if mask is None or not mask.any() else mask,
                         None if core is None or not core.any() else core)


class OracleExclusion:
    """Hand and operated object from a synthetic sequence's `labels/` (0 static, 255 hand, k the k-th
    object of `<SEQUENCE>.json`) and `matched_cues.csv` (the OBJECT column names who moves when)."""

    def __init__(self, seq_dir: Path, timestamps: np.ndarray):
        from streamer.errors import InputError
        from streamer.sources.images import stamp_of

        files = [(stamp_of(p), p) for p in sorted((seq_dir / "labels").glob("*.png"))]
        files = sorted((t * 1e-9, p) for t, p in files if t is not None)
        if not files:
            raise InputError(f"{seq_dir / 'labels'}: --exclude oracle needs the synthetic label images")
        t_lab = np.array([t for t, _ in files])
        j = np.clip(np.searchsorted(t_lab, timestamps), 0, len(t_lab) - 1)
        j = np.where((j > 0) & (np.abs(t_lab[j - 1] - timestamps) < np.abs(t_lab[j] - timestamps)), j - 1, j)
        # Seconds as float64 near 1.7e9 resolve ~0.2 µs: a match within 1 ms is the same stamp.
        self.paths = [files[k][1] if abs(t_lab[k] - t) < 1e-3 else None
                      for k, t in zip(j, timestamps, strict=True)]
        names = list(json.loads((seq_dir / f"{seq_dir.name}.json").read_text()))
        self.active: dict[int, int] = {}
        with open(seq_dir / "matched_cues.csv", newline="") as f:
            for row in csv.DictReader(f):
                if row.get("OBJECT") in names:
                    for i in range(int(row["CUE_START"]), int(row["CUE_END"]) + 1):
                        self.active[i] = names.index(row["OBJECT"]) + 1

    def __call__(self, frame) -> Exclusion:
        import cv2

        path = self.paths[frame.index] if frame.index < len(self.paths) else None
        if path is None:
            return Exclusion(frame.hand_mask)
        lab = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        mask = lab == 255
        if frame.index in self.active:
            mask |= lab == self.active[frame.index]
        return Exclusion(mask)


def estimate_trajectory(source, provider, start: int = 0, stop: int | None = None, quiet: bool = True,
                        exclude=None):
    """Run `provider` over source[start:stop]. Returns (indices, T_wc (N,4,4) NaN where unknown,
    per-frame wall and CPU milliseconds (N, 2), the map of each pose (N,), -1 where unknown). A frame
    that cannot be decoded is skipped with a warning. exclude: frame → `Exclusion` (default: the frame's
    hand mask)."""
    from streamer.errors import FrameError

    stop = len(source) if stop is None else min(stop, len(source))
    indices, T, ms, maps = [], [], [], []
    unknown = 0
    for i in tqdm(range(start, stop), unit="frame", disable=True if quiet else None, desc=getattr(source, "name", "")):
        try:
            frame = source[i]
        except FrameError as e:
            log.warning("%s (frame %d skipped)", e, i)
            continue
        exclusion = Exclusion(frame.hand_mask) if exclude is None else exclude(frame)
        if exclusion.mask is not None and not exclusion.mask.any():
            frame = dataclasses.replace(frame, hand_mask=None)  # providers add the frame's own hand mask
        t0, c0 = time.perf_counter(), time.process_time()
        est = provider(frame, exclusion)
        ms.append(((time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3))
        indices.append(i)
        if est.T_wc is None:
            unknown += 1
            if unknown <= 3:
                log.warning("frame %d: no pose (%s)", i, est.reason)
        T.append(est.T_wc if est.T_wc is not None else np.full((4, 4), np.nan))
        maps.append(est.map if est.T_wc is not None else -1)
    return (np.array(indices, dtype=int), np.array(T).reshape(-1, 4, 4), np.array(ms).reshape(-1, 2),
            np.array(maps, dtype=int))


def main(args) -> int:
    from streamer.config import load_config
    from streamer.errors import InputError
    from streamer.formats import write_tum
    from streamer.poses import make_pose_provider
    from streamer.sources import open_source

    cfg = load_config(args.config, args.overrides)  # validated before any data is read
    source = open_source(args.seq)
    if not 0 <= args.start < len(source):
        raise InputError(f"--start {args.start}: the sequence has {len(source)} frames")
    stop = None if args.frames is None else args.start + args.frames
    provider = make_pose_provider(args.method, source, cfg)
    exclude = None
    if args.exclude == "oracle":
        exclude = OracleExclusion(Path(args.seq), np.asarray(source.timestamps))
    elif args.exclude == "none":
        def exclude(frame):
            return Exclusion(np.zeros(frame.depth.shape, bool))
    elif args.exclude != "hand":
        exclude = RecordedExclusion(Path(args.exclude))
    idx, T_wc, ms, maps = estimate_trajectory(source, provider, args.start, stop, quiet=args.quiet, exclude=exclude)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_tum(out, np.asarray(source.timestamps)[idx], T_wc, maps)
    known = maps >= 0
    print(f"{args.method}: {known.sum()} of {len(idx)} frames with a pose, written to {out}; "
          f"{np.median(ms[:, 0]):.1f} ms/frame median ({np.median(ms[:, 1]):.1f} ms CPU), "
          f"{np.percentile(ms[:, 0], 95):.1f} ms p95")
    ids = np.unique(maps[known])
    if len(ids) > 1:
        print(f"{len(ids)} maps (tracking restarted after losing it; maps are not registered to each other): "
              + ", ".join(f"map {m} {(maps == m).sum()} frames" for m in ids))
    T_gt = getattr(source.gt, "T_wc", None)
    if T_gt is None:
        print("no ground-truth poses: no ATE")
        return 0
    T_gt = np.asarray(T_gt)[idx]
    fps = 1.0 / np.median(np.diff(source.timestamps)) if len(source.timestamps) > 1 else 15.0
    for m in ids:
        T_m = T_wc if len(ids) == 1 else np.where((maps == m)[:, None, None], T_wc, np.nan)
        _report(T_m, T_gt, fps, "" if len(ids) == 1 else f"map {m}: ")
    if not len(ids):
        print("no frame has a pose: no ATE")
    return 0


def _report(T_wc: np.ndarray, T_gt: np.ndarray, fps: float, prefix: str) -> None:
    """ATE, ATE-rot and RPE of one trajectory (NaN rows unknown) against the ground truth."""
    from streamer.poses.metrics import ate, ate_rot, rpe

    both = np.isfinite(T_wc.reshape(len(T_wc), -1)).all(axis=1) & np.isfinite(T_gt.reshape(len(T_gt), -1)).all(axis=1)
    if both.sum() < 2:
        print(f"{prefix}fewer than 2 frames with both an estimated and a ground-truth pose: no ATE")
        return
    a = ate(T_wc, T_gt)
    rot = ate_rot(T_wc, T_gt)
    r1 = rpe(T_wc, T_gt, delta=1)
    d = max(1, int(round(fps)))
    r_s = rpe(T_wc, T_gt, delta=d)
    print(f"{prefix}ATE {a.rmse * 100:.2f} cm RMSE ({a.percent:.2f} % of the {a.path_length:.2f} m path; "
          f"max {a.max * 100:.2f} cm) after SE(3) alignment, {a.frames} frames")
    print(f"{prefix}ATE-rot {rot.rmse_deg:.2f} deg RMSE (median {rot.median_deg:.2f}, max {rot.max_deg:.2f}) "
          "after full-pose alignment")
    print(f"{prefix}RPE per frame {r1.trans_rmse * 1000:.2f} mm, {r1.rot_rmse_deg:.3f} deg; "
          f"per {d} frames {r_s.trans_rmse * 1000:.1f} mm, {r_s.rot_rmse_deg:.2f} deg")
