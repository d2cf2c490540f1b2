"""The estimate of a run as a model a motion planner reads: URDF, or a scene-graph JSON.

    model = build(results)     the results JSON (docs/formats.md) → one joint per object, in one world
    to_urdf(model)             a URDF string: link `world`, per object a joint to a link `<object>_part`
    to_scene_graph(model)      the same as a dict; scene_graph_json(model) as the text `--json` writes

Pure functions: reading and writing the files is `streamer/commands/export.py`'s.
"""

from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from estimator.types import PRISMATIC, REVOLUTE
from streamer.results import _finite

WORLD = "world"
UNITS = {REVOLUTE: "rad", PRISMATIC: "m"}
# The URDF format requires effort and velocity on a revolute or prismatic limit. Only positions are
# observed: 0 says "not known" (the part has no actuator of its own); a planner sets its own.
EFFORT, VELOCITY = 0.0, 0.0


@dataclass
class Interaction:
    """One segment of an object, its joint position at the start and the end (rad or m)."""

    segment: int
    frames: tuple[int, int]
    position: tuple[float, float] | None  # None: not known (an older results file)


@dataclass
class Joint:
    """One object's joint, parent `world`: axis and origin in the world frame; position 0 is the part as
    first observed."""

    name: str
    object_id: int
    type: str  # REVOLUTE | PRISMATIC
    axis: np.ndarray  # (3,) unit
    origin: np.ndarray  # (3,) a point on the axis
    lower: float
    upper: float
    source: int | None  # the segment whose axis and origin these are; None: the run's fused object
    interactions: list[Interaction]
    note: str = ""

    @property
    def child(self) -> str:
        return f"{self.name}_part"

    @property
    def position_at_end(self) -> float | None:
        """The joint position after the last interaction: the part's state when the sequence ended."""
        last = self.interactions[-1].position
        return None if last is None else last[1]


@dataclass
class LeftOut:
    segment: int | None
    frames: tuple[int, int] | None
    reason: str

    def describe(self) -> str:
        where = "" if self.frames is None else f" (frames {self.frames[0]}-{self.frames[1]})"
        return f"segment {self.segment}{where}: {self.reason}"


@dataclass
class Model:
    robot: str
    sequence: str
    poses: str
    map: int
    joints: list[Joint] = field(default_factory=list)
    left_out: list[LeftOut] = field(default_factory=list)


@dataclass
class _Segment:
    """An estimated record of the results JSON, checked."""

    id: int
    object_id: int
    frames: tuple[int, int]
    map: int
    type: str
    axis: np.ndarray
    origin: np.ndarray
    theta_range: tuple[float, float]
    theta_start: float | None  # None: a results file written before these were recorded
    theta_end: float | None
    sigma: float | None
    num_tracks: int


# -- names and text ------------------------------------------------------------------------------

def urdf_name(text, fallback: str = "object") -> str:
    """A name that is safe in URDF, ROS frame ids and Rerun entity paths: ASCII letters, digits and '_',
    not starting with a digit."""
    name = re.sub(r"[^A-Za-z0-9_]+", "_", str(text)).strip("_") or fallback
    return f"{fallback}_{name}" if name[0].isdigit() else name


_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def _comment(text: str) -> ET.Element:
    """An XML comment of any text: characters XML cannot hold replaced, and no '--' inside."""
    text = _NOT_XML.sub("?", text)
    while "--" in text:
        text = text.replace("--", "- -")
    return ET.Comment(f" {text} ")


def _num(x: float) -> str:
    s = f"{float(x):.9g}"
    return "0" if s == "-0" else s


def _xyz(v) -> str:
    return " ".join(_num(x) for x in v)


# -- reading the results -------------------------------------------------------------------------

def _int(x, default: int) -> int:
    return int(x) if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) else default


def _float(x) -> float | None:
    ok = isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
    return float(x) if ok else None


def _vector(x, n: int) -> np.ndarray | None:
    if not isinstance(x, list | tuple) or len(x) != n:
        return None
    v = [_float(e) for e in x]
    return None if None in v else np.array(v)


def _frames(rec: dict) -> tuple[int, int] | None:
    s = rec.get("segment")
    if isinstance(s, list | tuple) and len(s) == 2 and all(_float(e) is not None for e in s):
        return int(s[0]), int(s[1])
    return None


def _parse(i: int, rec) -> _Segment | LeftOut:
    """Record `i` of "articulations" as an estimate, or why it is left out."""
    if not isinstance(rec, dict):
        return LeftOut(None, None, f"articulation record {i} is not an object")
    sid, frames = _int(rec.get("id"), i), _frames(rec)
    kind = rec.get("type")
    if kind not in (REVOLUTE, PRISMATIC) or rec.get("failure") is not None:
        cause = rec.get("failure") or "no joint type"
        status = rec.get("status")
        detail = f"{cause}: {status}" if isinstance(status, str) and status != "ok" else str(cause)
        return LeftOut(sid, frames, f"not estimated ({detail})")
    axis, origin = _vector(rec.get("axis"), 3), _vector(rec.get("origin"), 3)
    theta_range = _vector(rec.get("theta_range"), 2)
    if axis is None or not np.linalg.norm(axis) > 1e-9:
        return LeftOut(sid, frames, "its axis is not a finite, non-zero vector")
    if origin is None or theta_range is None:
        return LeftOut(sid, frames, "its origin or theta_range is missing or not finite")
    sigma = _float(rec.get("axis_sigma_deg"))
    return _Segment(
        id=sid, object_id=_int(rec.get("object_id"), -1), frames=frames or (-1, -1), map=_int(rec.get("map"), 0),
        type=kind, axis=axis / np.linalg.norm(axis), origin=origin,
        theta_range=(float(theta_range.min()), float(theta_range.max())),
        theta_start=_float(rec.get("theta_start")), theta_end=_float(rec.get("theta_end")),
        sigma=sigma if sigma is not None and sigma > 0 else None, num_tracks=_int(rec.get("num_tracks"), 0),
    )


def _support(s: _Segment) -> tuple:
    """Sort key, the best-supported interaction first: the smallest axis σ (a hand-cue estimate has
    none and comes after), then the most tracks, then the longest segment."""
    return (s.sigma is None, s.sigma or 0.0, -s.num_tracks, s.frames[0] - s.frames[1], s.id)


# -- one joint per object ------------------------------------------------------------------------

def _fused(rec, members: list[_Segment]) -> tuple[np.ndarray, np.ndarray] | None:
    """(axis, origin) of the results' `objects` entry `rec` when it is these members' fused joint."""
    if not isinstance(rec, dict) or rec.get("type") != members[0].type:
        return None
    axis, origin = _vector(rec.get("axis"), 3), _vector(rec.get("origin"), 3)
    segments = rec.get("segments")
    if axis is None or origin is None or not np.linalg.norm(axis) > 1e-9 or not isinstance(segments, list):
        return None
    if not {m.id for m in members} <= set(segments):
        return None
    return axis / np.linalg.norm(axis), origin


def _joint(name: str, members: list[_Segment], fused: tuple[np.ndarray, np.ndarray] | None = None) -> Joint:
    """The joint of one object from its interactions (in stream order).

    Axis and origin are `fused`, the run's per-object estimate (the σ-weighted mean of its interactions),
    when the results carry it, else the best-supported interaction's. Each interaction's θ is measured from its own
    anchor, so the positions are chained: position 0 is the part at the start of the first interaction,
    and each next one starts where the previous ended (nothing moves the part between interactions). An
    interaction whose axis points the other way (a closing one: opening is positive) counts negatively.
    As in the results, the axis's sign then makes the largest |position| positive."""
    best = min(members, key=_support)
    axis, origin, source = (best.axis, best.origin, best.id) if fused is None else (*fused, None)
    chained = all(m.theta_start is not None and m.theta_end is not None for m in members)
    lower = upper = position = 0.0
    interactions = []
    for m in members:
        sign = 1.0 if np.dot(m.axis, axis) >= 0 else -1.0
        start = m.theta_start if chained else 0.0
        lo, hi = sorted(sign * (t - start) for t in m.theta_range)
        lower, upper = min(lower, position + lo), max(upper, position + hi)
        if chained:
            end = position + sign * (m.theta_end - start)
            interactions.append(Interaction(m.id, m.frames, (position, end)))
            position = end
        else:
            interactions.append(Interaction(m.id, m.frames, None))
    if -lower > upper:
        axis, lower, upper = -axis, -upper, -lower
        for i in interactions:
            if i.position is not None:
                i.position = (-i.position[0], -i.position[1])
    note = "" if chained or len(members) == 1 else (
        "the results have no theta_start/theta_end (an older file): the limits join the interactions' ranges "
        "as if each started at position 0")
    return Joint(name, members[0].object_id, best.type, axis, origin, lower, upper, source, interactions, note)


def build(results: dict) -> Model:
    """One joint per object of a results dict, in the map of the most interactions; the rest left out.

    Raises ValueError when `results` is not a results JSON."""
    if not isinstance(results, dict) or not isinstance(results.get("articulations"), list):
        raise ValueError("not a results file (no 'articulations' list)")
    sequence = str(results.get("sequence") or "")
    model = Model(urdf_name(sequence, "artistream"), sequence, str(results.get("poses") or ""), 0)
    segments = []
    for i, rec in enumerate(results["articulations"]):
        parsed = _parse(i, rec)
        (segments if isinstance(parsed, _Segment) else model.left_out).append(parsed)
    if segments:  # the map of the most estimated segments, the lowest on a tie
        counts = Counter(s.map for s in segments)
        model.map = min(counts, key=lambda m: (-counts[m], m))
    objects: dict[str, list[_Segment]] = {}
    for s in segments:
        if s.map != model.map:
            model.left_out.append(LeftOut(s.id, s.frames, f"in odometry map {s.map}, not registered to map "
                                                          f"{model.map}, the map exported"))
            continue
        name = f"object_{s.object_id}" if s.object_id >= 0 else f"segment_{s.id}"
        objects.setdefault(name, []).append(s)
    fused = {_int(o.get("object_id"), -1): o for o in results.get("objects") or [] if isinstance(o, dict)}
    for name, members in objects.items():
        members = sorted(members, key=lambda s: (s.frames[0], s.id))
        model.joints.append(_joint(name, members, _fused(fused.get(members[0].object_id), members)))
    model.left_out.sort(key=lambda o: (o.segment is None, o.segment or 0))
    return model


# -- writers -------------------------------------------------------------------------------------

def to_urdf(model: Model) -> str:
    """The model as URDF: the root link `world`, per object a joint and its child link (no geometry is
    known, so the links have none); comments say what each is and what was left out."""
    robot = ET.Element("robot", name=model.robot)
    poses = f"the '{model.poses}' poses" if model.poses else "the poses"
    of = f" of sequence '{model.sequence}'" if model.sequence else ""
    robot.append(_comment(f"ArtiStream estimate{of} (artistream export)"))
    robot.append(_comment(f"{WORLD}: the world frame of {poses} the run used, odometry map {model.map}; "
                          "axes and origins are in it, in metres"))
    ET.SubElement(robot, "link", name=WORLD)
    if not model.joints:
        robot.append(_comment("no estimated joint: the results hold no interaction with an estimate"))
    for j in model.joints:
        seen = ", ".join(f"{i.segment} (frames {i.frames[0]}-{i.frames[1]})" for i in j.interactions)
        end = j.position_at_end
        source = "fused over its interactions" if j.source is None else f"from segment {j.source}"
        robot.append(_comment(f"{j.name}: {j.type}, axis and origin {source}; interactions "
                              f"{seen}. Position 0 is the part as first observed"
                              + ("" if end is None else f"; at the end it was {_num(end)} {UNITS[j.type]}")))
        if j.note:
            robot.append(_comment(j.note))
        ET.SubElement(robot, "link", name=j.child)
        joint = ET.SubElement(robot, "joint", name=j.name, type=j.type)
        ET.SubElement(joint, "parent", link=WORLD)
        ET.SubElement(joint, "child", link=j.child)
        ET.SubElement(joint, "origin", xyz=_xyz(j.origin), rpy="0 0 0")
        ET.SubElement(joint, "axis", xyz=_xyz(j.axis))
        ET.SubElement(joint, "limit", lower=_num(j.lower), upper=_num(j.upper), effort=_num(EFFORT),
                      velocity=_num(VELOCITY))
    for o in model.left_out:
        robot.append(_comment(f"left out: {o.describe()}"))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def scene_graph_json(model: Model) -> str:
    """`to_scene_graph` as JSON text, indented, with each vector on one line."""
    text = json.dumps(_finite(to_scene_graph(model)), indent=2, allow_nan=False)
    # A list of numbers onto one line. Only the encoder writes a raw newline: strings hold theirs escaped.
    scalar = r"(?:-?[0-9.eE+-]+|null)"
    items = re.compile(rf"\[\n\s*({scalar}(?:,\n\s*{scalar})*)\n\s*\]")
    return items.sub(lambda m: "[" + re.sub(r",\n\s*", ", ", m.group(1)) + "]", text) + "\n"


def to_scene_graph(model: Model) -> dict:
    """The model as a JSON-ready dict: the same joints, with each object's interactions."""
    objects = []
    for j in model.joints:
        joint = {"name": j.name, "type": j.type, "parent": WORLD, "child": j.child, "axis": j.axis.tolist(),
                 "origin": j.origin.tolist(), "limits": {"lower": j.lower, "upper": j.upper},
                 "unit": UNITS[j.type], "from_segment": j.source}
        objects.append({
            "name": j.name,
            "object_id": j.object_id,
            "joint": joint,
            "position_at_end": j.position_at_end,
            "interactions": [{"segment": i.segment, "frames": list(i.frames),
                              "position": None if i.position is None else list(i.position)}
                             for i in j.interactions],
            **({"note": j.note} if j.note else {}),
        })
    left_out = [{"segment": o.segment, "frames": None if o.frames is None else list(o.frames), "reason": o.reason}
                for o in model.left_out]
    return {"sequence": model.sequence, "poses": model.poses, "frame": WORLD, "map": model.map,
            "robot": model.robot, "objects": objects, "left_out": left_out}
