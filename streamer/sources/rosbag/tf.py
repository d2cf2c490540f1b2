"""Transforms of a ROS bag: /tf and /tf_static as a tree of timed edges, interpolated (linear translation,
slerp rotation) and composed along the path from one frame to another."""

from __future__ import annotations

import logging
from array import array

import numpy as np
from scipy.spatial.transform import Rotation

from streamer.errors import InputError

log = logging.getLogger(__name__)

def pose_matrices(xyz: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    """(N, 4, 4) from (N, 3) translations and (N, 4) unit scalar-last quaternions."""
    T = np.tile(np.eye(4), (len(xyz), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(q_xyzw).as_matrix()
    T[:, :3, 3] = xyz
    return T


def interpolate(stamps: np.ndarray, xyz: np.ndarray, q_xyzw: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Poses at times `t` (N,) from samples at sorted, distinct `stamps` (M,) (integers, nanoseconds):
    translation linear, rotation slerp; NaN outside [stamps[0], stamps[-1]]. (N, 4, 4)."""
    t = np.asarray(t, np.int64)
    out = np.full((len(t), 4, 4), np.nan)
    if not len(stamps):
        return out
    inside = (t >= stamps[0]) & (t <= stamps[-1])
    ti = t[inside]
    lo = np.searchsorted(stamps, ti, side="right") - 1
    hi = np.minimum(lo + 1, len(stamps) - 1)
    span = (stamps[hi] - stamps[lo]).astype(float)
    f = np.divide((ti - stamps[lo]).astype(float), span, out=np.zeros(len(ti)), where=span > 0)[:, None]
    q0, q1 = q_xyzw[lo], q_xyzw[hi]
    dot = np.sum(q0 * q1, axis=1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # the shorter way round
    theta = np.arccos(np.clip(np.abs(dot), 0.0, 1.0))
    sin = np.sin(theta)
    near = sin < 1e-9  # (almost) the same rotation: linear is exact enough, and slerp divides by 0
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1 - f, np.sin((1 - f) * theta) / safe)
    w1 = np.where(near, f, np.sin(f * theta) / safe)
    q = w0 * q0 + w1 * q1
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    out[inside] = pose_matrices(xyz[lo] + f * (xyz[hi] - xyz[lo]), q)
    return out


def rigid_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms (NaN stays NaN)."""
    R, p = T[..., :3, :3], T[..., :3, 3:]
    out = np.zeros_like(T)
    out[..., :3, :3] = np.swapaxes(R, -1, -2)
    out[..., :3, 3:] = -np.swapaxes(R, -1, -2) @ p
    out[..., 3, 3] = 1.0
    return out


def _unit_quaternion(q_xyzw) -> np.ndarray | None:
    q = np.asarray(q_xyzw, float)
    norm = np.linalg.norm(q)
    return q / norm if np.isfinite(norm) and norm > 1e-6 else None


def _matrix(xyz, q_xyzw) -> np.ndarray | None:
    """T from a translation and a quaternion; None for a non-finite one or a zero quaternion."""
    q = _unit_quaternion(q_xyzw)
    if q is None or not np.isfinite(xyz).all():
        return None
    return pose_matrices(np.asarray([xyz], float), q[None])[0]


class Samples:
    """Timestamped poses, appended one by one (packed, 8 bytes a number) and read as arrays sorted by
    stamp, duplicates dropped."""

    def __init__(self):
        self._stamps, self._values = array("q"), array("d")
        self._arrays = None

    def add(self, stamp_ns: int, xyz, q_xyzw) -> bool:
        """False (not added) for a non-finite pose or a zero quaternion."""
        q = _unit_quaternion(q_xyzw)
        if q is None or not np.isfinite(xyz).all():
            return False
        self._stamps.append(stamp_ns)
        self._values.extend((*map(float, xyz), *q))
        self._arrays = None
        return True

    def __len__(self) -> int:
        return len(self._stamps)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(stamps (M,) int64 ns, xyz (M, 3), q_xyzw (M, 4))."""
        if self._arrays is None:
            stamps = np.frombuffer(self._stamps, np.int64) if len(self) else np.zeros(0, np.int64)
            values = np.frombuffer(self._values, float).reshape(-1, 7) if len(self) else np.zeros((0, 7))
            order = np.argsort(stamps, kind="stable")
            stamps, values = stamps[order], values[order]
            keep = np.concatenate([[True], np.diff(stamps) > 0]) if len(stamps) else np.zeros(0, bool)
            self._arrays = stamps[keep], values[keep, :3], values[keep, 3:]
        return self._arrays

    def at(self, t_ns: np.ndarray) -> np.ndarray:
        return interpolate(*self.arrays(), t_ns)


class TfTree:
    """The transforms of /tf and /tf_static: each frame's parent and the parent → child transform, fixed
    (/tf_static: the last one published) or sampled in time (/tf: interpolated between samples, NaN
    outside them). Frame names are taken without a leading '/'."""

    def __init__(self):
        self.parent: dict[str, str] = {}
        self.static: dict[str, np.ndarray] = {}  # child → T_parent_child
        self.samples: dict[str, Samples] = {}  # child → its T_parent_child over time
        self.conflicts: set[str] = set()  # children published with two parents (the second ignored)

    def add(self, parent: str, child: str, stamp_ns: int, xyz, q_xyzw, static: bool) -> None:
        parent, child = parent.strip("/"), child.strip("/")
        T = _matrix(xyz, q_xyzw)
        if not parent or not child or parent == child or T is None:
            return
        if self.parent.setdefault(child, parent) != parent:
            if child not in self.conflicts:
                log.warning("tf: %s has two parents, %s and %s; the transforms from %s are ignored",
                            child, self.parent[child], parent, parent)
            self.conflicts.add(child)
            return
        if static:
            self.static[child] = T
        else:
            self.samples.setdefault(child, Samples()).add(stamp_ns, xyz, q_xyzw)

    @property
    def frames(self) -> set[str]:
        return set(self.parent) | set(self.parent.values())

    def ancestors(self, frame: str) -> list[str]:
        """[frame, its parent, ..., the root]."""
        up, seen = [frame], {frame}
        while (p := self.parent.get(up[-1])) is not None and p not in seen:  # a cycle ends at its start
            up.append(p)
            seen.add(p)
        return up

    def root(self, frame: str) -> str:
        return self.ancestors(frame)[-1]

    def path(self, parent: str, child: str) -> list[str] | None:
        """The frames from `parent` to `child` through the tree, or None when they are not connected."""
        up_c, up_p = self.ancestors(child), self.ancestors(parent)
        common = next((f for f in up_c if f in up_p), None)
        if common is None:
            return None
        return up_p[:up_p.index(common) + 1] + up_c[:up_c.index(common)][::-1]

    def moving(self, path: list[str]) -> list[tuple[str, str]]:
        """The edges of `path` that /tf samples in time."""
        return [(a, b) for a, b in zip(path, path[1:], strict=False)
                if (b in self.samples and self.parent.get(b) == a) or (a in self.samples and self.parent.get(a) == b)]

    def lookup(self, parent: str, child: str, t_ns: np.ndarray) -> np.ndarray:
        """T_parent_child at times `t_ns` (N,), (N, 4, 4): the transforms along the tree path composed,
        each interpolated at t; NaN where a sampled one does not cover t."""
        up_c, up_p = self.ancestors(child), self.ancestors(parent)
        common = next((f for f in up_c if f in up_p), None)
        if common is None:
            raise InputError(f"tf: {parent} and {child} are not connected")
        return rigid_inverse(self._from(common, up_p, t_ns)) @ self._from(common, up_c, t_ns)

    def _from(self, ancestor: str, up: list[str], t_ns: np.ndarray) -> np.ndarray:
        """T_ancestor_frame for up = [frame, ..., ancestor, ...]."""
        T = np.tile(np.eye(4), (len(t_ns), 1, 1))
        for frame in up[:up.index(ancestor)]:
            edge = self.samples[frame].at(t_ns) if frame in self.samples else self.static[frame]
            T = edge @ T
        return T
