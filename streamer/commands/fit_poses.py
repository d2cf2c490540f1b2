"""`artistream fit-poses PATH [--format sturm|tum]`: the articulation back-end alone on a part-pose
trajectory; prints the joint as JSON.

Formats: `sturm` — `x y z qx qy qz qw [width height]` per line (the TUM articulation stack's logs, e.g.
shared/data/sturm-articulation/door.txt); `tum` — `timestamp x y z qx qy qz qw`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from streamer.cli import add_config_arguments
from streamer.errors import InputError
from streamer.results import _finite


def add_arguments(p) -> None:
    p.add_argument("path", metavar="PATH", help="part-pose trajectory file")
    p.add_argument("--format", choices=("sturm", "tum"), default="sturm", help="file format (default: sturm)")
    add_config_arguments(p)


def read_sturm(path: str | Path) -> np.ndarray:
    """Poses (N,4,4) from a Sturm articulation log; a malformed line raises InputError naming it."""
    from streamer.formats import pose_from_xyz_quat, read_text

    path = Path(path)
    text = read_text(path)
    poses = []
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        fields = s.replace(",", " ").split()
        if len(fields) not in (7, 9):
            raise InputError(f"{path}:{n}: expected 7 or 9 values 'x y z qx qy qz qw [width height]', "
                             f"got {len(fields)}")
        try:
            v = [float(x) for x in fields]
        except ValueError:
            raise InputError(f"{path}:{n}: expected numbers, got {s!r}") from None
        poses.append(pose_from_xyz_quat(v[0:3], v[3:7], where=f"{path}:{n}: "))
    if not poses:
        raise InputError(f"{path}: no poses")
    return np.asarray(poses)


def main(args) -> int:
    from estimator.joint import fit_poses
    from streamer.config import load_config

    cfg = load_config(args.config, args.overrides)
    if args.format == "tum":
        from streamer.formats import read_tum

        T = read_tum(args.path).T
    else:
        T = read_sturm(args.path)
    try:
        j = fit_poses(T, cfg.graph)
    except ValueError as e:
        raise InputError(f"{args.path}: {e}") from None
    out = {
        "type": j.type,
        "axis": j.axis.tolist(),
        "origin": j.origin.tolist(),
        "twist": j.twist.tolist(),
        "theta_range": list(j.theta_range),
        "thetas": j.thetas.tolist(),
        "axis_sigma_deg": float(j.axis_sigma_deg),
        "num_poses": int(len(T)),
    }
    json.dump(_finite(out), sys.stdout, allow_nan=False)
    sys.stdout.write("\n")
    return 0
