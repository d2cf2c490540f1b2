"""A right hand and arm built from ellipsoids and capsules (palm, three phalanges per finger, thumb,
forearm, upper arm), posed per frame: it enters from the lower right, reaches the handle, closes its
fingers, moves rigidly with the part (T_wH = exp(ξθ_t) exp(ξθ_g)⁻¹ T_wH(grasp)), opens, backs off and
leaves. The arm hangs from a shoulder that moves with the camera (the person holds the camera).

Hand frame H: origin at the palm centre, x along the fingers, z out of the palm (the palm faces +z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .geometry import HAND, Piece, apply, capsule, ellipsoid, rot_axis, rt
from .scene import Scene
from .script import Script, min_jerk

# camera-frame anchors (m): where the hand is outside the view, where a resting hand hangs in view,
# and the shoulder of the person holding the camera
ENTRY_C = np.array([0.34, 0.44, 0.22])
REST_C = np.array([0.14, 0.2, 0.5])
SHOULDER_C = np.array([0.24, 0.3, 0.07])  # just in front of the image plane, far outside the view
UPPER, FORE = 0.30, 0.27

_FINGERS = [  # (y offset, length) index .. little; the thumb is on -y
    (-0.026, 0.082),
    (-0.008, 0.09),
    (0.01, 0.084),
    (0.027, 0.066),
]


@dataclass
class HandPose:
    T_wH: np.ndarray  # (4, 4)
    curl: float  # 0 open .. 1 closed around a bar


def hand_pieces(pose: HandPose, shoulder_w: np.ndarray, material: int, bend_w: np.ndarray) -> list[Piece]:
    """The hand's meshes in world coordinates for one frame."""
    T = pose.T_wH
    R = T[:3, :3]
    out = [ellipsoid(apply(T, np.array([0.0, 0.0, 0.0])), [0.048, 0.043, 0.015], R, material, HAND)]
    bend = np.deg2rad(12 + 68 * pose.curl)
    for y, L in _FINGERS:
        p = np.array([0.04, y, 0.002])
        d = np.array([1.0, 0.0, 0.0])
        r = 0.0095 if abs(y) < 0.02 else 0.0085
        for k, frac in enumerate((0.45, 0.3, 0.25)):
            d = rot_axis([0, -1, 0], bend * (0.8 if k == 0 else 1.0)) @ d
            q = p + d * L * frac
            out.append(capsule(apply(T, p), apply(T, q), r, r * 0.93, material, HAND, n_around=10, n_cap=3))
            p, r = q, r * 0.93
    # thumb: from the heel of the palm towards the index finger, curling across the palm when closed
    p = np.array([-0.015, -0.035, 0.008])
    d = np.array([0.55, -0.65, 0.5]) * (1 - pose.curl) + np.array([0.75, 0.05, 0.65]) * pose.curl
    d /= np.linalg.norm(d)
    for L, r in ((0.045, 0.0125), (0.035, 0.011)):
        q = p + d * L
        out.append(capsule(apply(T, p), apply(T, q), r, r * 0.92, material, HAND, n_around=10, n_cap=3))
        p = q
        d = rot_axis([0, -1, 0], 0.3 + 0.5 * pose.curl) @ d
    # wrist, forearm and upper arm by two-link inverse kinematics towards the shoulder
    wrist = apply(T, np.array([-0.055, 0.0, 0.0]))
    elbow = _elbow(shoulder_w, wrist, bend_w)
    out.append(capsule(wrist, elbow, 0.03, 0.04, material, HAND, n_around=12, n_cap=3))
    out.append(capsule(elbow, shoulder_w, 0.042, 0.05, material, HAND, n_around=12, n_cap=3))
    return out


def _elbow(s: np.ndarray, w: np.ndarray, bend: np.ndarray) -> np.ndarray:
    d = w - s
    L = float(np.linalg.norm(d))
    u = d / max(L, 1e-9)
    if L >= UPPER + FORE - 1e-3:
        return s + u * UPPER
    a = (UPPER**2 - FORE**2 + L**2) / (2 * L)
    h = np.sqrt(max(UPPER**2 - a**2, 0.0))
    e = bend - u * (bend @ u)
    e /= max(np.linalg.norm(e), 1e-9)
    return s + u * a + e * h


def grasp_pose(handle, bar, normal, shoulder) -> np.ndarray:
    """T_wH closing on a handle bar: palm facing the front, fingers across the bar pointing away from
    the body, tilted so that the fingers wrap around the bar and the wrist stays off the surface."""
    z = -normal
    x = np.cross(bar, normal)
    if x @ (handle - shoulder) < 0:
        x = -x
    x = rot_axis(bar, 0.0) @ x
    tilt = rot_axis(np.cross(z, x), np.deg2rad(20))
    x, z = tilt @ x, tilt @ z
    y = np.cross(z, x)
    R = np.stack([x, y, z], 1)
    # bar sits in front of the finger roots: palm centre 3.5 cm behind and 3 cm off the bar
    p = handle - R @ np.array([0.035, 0.0, 0.0]) + normal * 0.032
    return rt(R, p)


def _cam_pose(T_wc: np.ndarray, p_c: np.ndarray) -> np.ndarray:
    """A relaxed hand at camera-frame point p_c: fingers forward and down, palm facing left/inwards."""
    R_c = np.stack(
        [
            np.array([0.0, 0.5, 1.0]) / np.sqrt(1.25),
            np.array([0.0, 1.0, -0.5]) / np.sqrt(1.25),
            np.array([1.0, 0.0, 0.0]),
        ],
        1,
    )
    R_c = np.stack([R_c[:, 0], np.cross(R_c[:, 2], R_c[:, 0]), R_c[:, 2]], 1)
    return rt(T_wc[:3, :3] @ R_c, T_wc[:3, :3] @ p_c + T_wc[:3, 3])


def _blend(Ta: np.ndarray, Tb: np.ndarray, s: float) -> np.ndarray:
    s = float(min_jerk(np.array(s)))
    r = Slerp([0, 1], Rotation.from_matrix([Ta[:3, :3], Tb[:3, :3]]))(s)
    return rt(r.as_matrix(), Ta[:3, 3] + (Tb[:3, 3] - Ta[:3, 3]) * s)


def hand_track(scene: Scene, script: Script, T_wc: np.ndarray) -> list[HandPose | None]:
    """Per frame the hand pose, or None where no hand is in the scene (between interactions, easy)."""
    N = script.frames
    out: list[HandPose | None] = [None] * N
    prev_rest: HandPose | None = None  # hard: the hand was not fully retracted
    acts = script.interactions
    for i, a in enumerate(acts):
        part = scene.parts[a.part]
        shoulder_g = apply(T_wc[a.grasp], SHOULDER_C)
        Tg0 = part.T(script.theta[a.grasp, a.part])
        handle = apply(Tg0, part.handle)
        bar = Tg0[:3, :3] @ part.bar
        normal = Tg0[:3, :3] @ part.normal
        G = grasp_pose(handle, bar, normal, shoulder_g)
        pre = G.copy()
        pre[:3, 3] += normal * 0.09
        start_pose = prev_rest.T_wH if prev_rest is not None else _cam_pose(T_wc[a.start], ENTRY_C)
        close = max(a.move_start - a.grasp, 1)
        for t in range(a.start, a.grasp):
            s = (t - a.start) / max(a.grasp - a.start, 1)
            T = _blend(start_pose, pre, s)
            out[t] = HandPose(T, 0.15 + 0.1 * s)
        for t in range(a.grasp, a.move_start):
            s = (t - a.grasp) / close
            out[t] = HandPose(_blend(pre, G, min(1.0, 1.6 * s)), 0.25 + 0.75 * float(min_jerk(np.array(s))))
        Tinv = np.linalg.inv(Tg0)
        for t in range(a.move_start, a.leave):
            M = part.T(script.theta[t, a.part]) @ Tinv
            Th = M @ G
            curl = 1.0
            if t >= a.release:  # fingers open, the hand backs off along the front's normal
                s = (t - a.release) / max(a.leave - a.release, 1)
                curl = 1.0 - 0.75 * s
                Th = Th.copy()
                Th[:3, 3] += (M[:3, :3] @ normal) * 0.06 * float(min_jerk(np.array(s)))
            out[t] = HandPose(Th, curl)
        last = out[a.leave - 1] if a.leave > a.move_start else HandPose(G, 1.0)
        nxt = acts[i + 1].start if i + 1 < len(acts) else N
        goal_c = ENTRY_C if a.retract else REST_C
        for t in range(a.leave, a.end + 1):
            s = (t - a.leave) / max(a.end - a.leave, 1)
            out[t] = HandPose(_blend(last.T_wH, _cam_pose(T_wc[t], goal_c), s), last.curl * (1 - s) + 0.2 * s)
        if a.retract:
            prev_rest = None
        else:
            for t in range(a.end + 1, nxt):  # the resting hand, held in view, moves with the body
                out[t] = HandPose(_cam_pose(T_wc[t], REST_C), 0.2)
            prev_rest = HandPose(_cam_pose(T_wc[nxt], REST_C), 0.2) if nxt < N else None
    return out


def shoulder_and_bend(T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shoulder in world for a camera pose, and the direction the elbow bends to (down and outwards)."""
    s = apply(T_wc, SHOULDER_C)
    bend = T_wc[:3, :3] @ np.array([0.6, 0.8, 0.0])
    return s, bend
