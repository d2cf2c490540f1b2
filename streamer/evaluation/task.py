"""One sequence's evaluation, as one task an engine can run anywhere the sequence is readable: stream
it, record the live estimates, score every interaction. The task writes nothing; it returns a
JSON-able record and the driver writes it (on a cluster, only the driver sees the output folder)."""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from estimator.frame import Frame
from estimator.metrics import axis_angle_error, axis_distance
from estimator.types import StepOutput
from streamer.sinks.base import NullSink

RECORD_VERSION = 2  # 2: rows carry range_ratio


@dataclass(frozen=True)
class Settings:
    """What an evaluation's figures depend on besides the data; a resumed run must have the same."""

    poses: str = "gt"
    hands: str | None = None
    tracker: str | None = None
    config: tuple[str, ...] = ()
    overrides: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        return {**asdict(self), "config": list(self.config), "overrides": list(self.overrides)}


@dataclass(frozen=True)
class Job:
    seq: str  # the sequence folder, as the worker reads it
    key: str  # its path under the evaluated root (unique; names the record)
    scene: str
    settings: Settings


class LiveRecorder(NullSink):
    """A sink that keeps what the results file does not: each live estimate of an open segment, and
    the segment events (when a segment opened, and the ones discarded)."""

    def __init__(self):
        self.live: list[dict] = []
        self.opened: dict[int, int] = {}  # segment → frame on which it opened
        self.discarded: list[tuple[int, int, str]] = []

    def log(self, frame: Frame, out: StepOutput) -> None:
        for ev in out.events:
            if ev.kind == "opened":
                self.opened[ev.segment_id] = out.frame
            elif ev.kind == "discarded":
                self.discarded.append((int(ev.start), int(ev.end if ev.end is not None else out.frame), ev.reason))
        j = out.estimate
        if j is not None and out.world is not None:
            self.live.append({"segment": int(out.world.segment_id), "frame": int(out.frame), "type": j.type,
                              "axis": [float(v) for v in j.axis], "origin": [float(v) for v in j.origin],
                              "axis_sigma_deg": float(j.axis_sigma_deg)})


def _synthetic_meta(seq: Path) -> tuple[str | None, dict[str, str]]:
    """(preset, {object: front material}) from a generated sequence's metadata.yaml; (None, {}) for
    other data."""
    try:
        meta = yaml.safe_load((seq / "metadata.yaml").read_text())
        materials = {str(k): str(v["appearance"]) for k, v in meta.get("objects", {}).items() if "appearance" in v}
        return meta.get("preset"), materials
    except (OSError, yaml.YAMLError, AttributeError, TypeError):
        return None, {}


def _joint_states(seq: Path, frames: int) -> dict[str, np.ndarray] | None:
    """{object: θ per frame} from a generated sequence's joint_states.csv; None for other data."""
    from streamer.synth.truth import load_axes, read_joint_states

    if not (seq / "joint_states.csv").is_file():
        return None
    names = list(load_axes(seq))
    theta = read_joint_states(seq, names, frames)
    return {name: theta[:, k] for k, name in enumerate(names)}


def _convergence(rows, live: list[dict], opened: dict[int, int], gt, align) -> list[dict]:
    """Per matched interaction: θ_err (and d) of each live estimate against frames since its segment opened."""
    out = []
    for row in rows:
        if row.segment_id < 0 or row.object is None or row.object not in gt.axes:
            continue
        mine = [e for e in live if e["segment"] == row.segment_id]
        if not mine:
            continue
        A = align.get(row.map) if isinstance(align, dict) else align
        if isinstance(align, dict) and A is None:
            continue
        truth = gt.axes[row.object]
        t0 = opened.get(row.segment_id, row.pred_start)
        curve = {"object": row.object, "gt_type": row.gt_type, "segment": row.segment_id,
                 "frames_since_open": [], "theta_err_deg": [], "d_m": [], "type": [],
                 "final": {"frames_since_open": row.pred_end - t0, "theta_err_deg": row.theta_err_deg}}
        for e in mine:
            axis, origin = np.asarray(e["axis"], float), np.asarray(e["origin"], float)
            if A is not None:
                axis, origin = A[:3, :3] @ axis, A[:3, :3] @ origin + A[:3, 3]
            curve["frames_since_open"].append(e["frame"] - t0)
            curve["theta_err_deg"].append(float(np.degrees(axis_angle_error(axis, truth.axis))))
            curve["d_m"].append(float(axis_distance(origin, axis, truth.position, truth.axis))
                                if truth.type == "revolute" and e["type"] == "revolute" else None)
            curve["type"].append(e["type"])
        out.append(curve)
    return out


@dataclass
class Record:
    """What one task returns (and the driver stores as `runs/KEY.json`)."""

    version: int
    sequence: str
    key: str
    scene: str
    settings: dict
    preset: str | None = None  # generated sequences: easy | hard
    frames: int = 0
    results: dict = field(default_factory=dict)
    rows: list[dict] = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    ground_truth: list[dict] = field(default_factory=list)  # the true interactions
    discarded: list[list] = field(default_factory=list)
    convergence: list[dict] = field(default_factory=list)
    odometry: dict | None = None
    trajectory: dict | None = None  # timestamps, T_wc, maps of the estimated poses


def evaluate_sequence(job: Job) -> dict:
    """Run and score one sequence; returns `Record` as a dict (JSON-able, NaN as float)."""
    from streamer.commands.run import config_from_args, run_sequence
    from streamer.evaluation.protocol import align_maps, score_sequence
    from streamer.poses.metrics import per_map
    from streamer.sources import open_source

    s = job.settings
    args = argparse.Namespace(seq=job.seq, poses=s.poses, hands=s.hands, tracker=s.tracker, playback="fast",
                              rerun="none", results=None, start=0, frames=None, strict=False, quiet=True,
                              record_exclusion=None, config=list(s.config), overrides=list(s.overrides))
    recorder = LiveRecorder()
    run = run_sequence(args, config_from_args(args), sink=recorder)
    source = open_source(job.seq)
    gt = source.gt
    align = odometry = trajectory = None
    if s.poses != "gt":
        t = np.asarray(source.timestamps)[run.frames]
        trajectory = {"timestamps": t.tolist(), "T_wc": run.T_wc.tolist(), "maps": run.maps.tolist()}
        odometry = {"frames": int(len(run.frames)), "no_pose": int((run.maps < 0).sum()), "maps": None}
        if gt.T_wc is not None:
            T_gt = np.asarray(gt.T_wc)[run.frames]
            align = align_maps(run.T_wc, T_gt, run.maps)
            odometry["maps"] = per_map(run.T_wc, T_gt, run.maps)
    preset, materials = _synthetic_meta(Path(job.seq))
    rows, counts = score_sequence(run.results, gt, scene=job.scene, world_align=align,
                                  discarded=recorder.discarded, materials=materials,
                                  joint_states=_joint_states(Path(job.seq), len(source)))
    record = Record(
        RECORD_VERSION, source.name, job.key, job.scene, s.as_dict(), preset, frames=len(source), results=run.results,
        rows=[{**asdict(r), "outcome": r.outcome.value} for r in rows], counts=counts,
        ground_truth=[{"start": g.start, "end": g.end, "object": g.object} for g in gt.segments],
        discarded=[list(d) for d in recorder.discarded],
        convergence=_convergence(rows, recorder.live, recorder.opened, gt, align),
        odometry=odometry, trajectory=trajectory,
    )
    return asdict(record)
