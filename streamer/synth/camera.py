"""Handheld ego-centric camera: intrinsics, viewpoints in front of each operated part, walking between
them, head-like rotations and hand tremor. Poses are T_wc (camera-to-world, OpenCV axes)."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .geometry import rot_axis
from .scene import Scene
from .script import Script, min_jerk


def intrinsics(width: int, height: int) -> np.ndarray:
    """A 62° horizontal field of view (fx = 0.82 W, 525 px at 640), principal point slightly off-centre."""
    f = 0.82 * width
    return np.array(
        [
            [f, 0.0, width / 2 - 0.5 + 1.5 * width / 640],
            [0.0, f, height / 2 - 0.5 - 1.0 * height / 480],
            [0.0, 0.0, 1.0],
        ]
    )


def look_at(c: np.ndarray, g: np.ndarray, roll: float = 0.0) -> np.ndarray:
    z = g - c
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], 1)
    if roll:
        R = R @ rot_axis([0, 0, 1], roll)
    return R


def _band_noise(rng, n: int, fps: float, f_lo: float, f_hi: float, dims: int = 3) -> np.ndarray:
    """Unit-RMS noise limited to [f_lo, f_hi] Hz (sum of random sinusoids)."""
    t = np.arange(n) / fps
    out = np.zeros((n, dims))
    for d in range(dims):
        for _ in range(6):
            fr = rng.uniform(f_lo, f_hi)
            out[:, d] += np.sin(2 * np.pi * fr * t + rng.uniform(0, 2 * np.pi))
    return out / np.sqrt(3.0)


def viewpoint(scene: Scene, part, rng, hard: bool) -> tuple[np.ndarray, np.ndarray]:
    """Where a person stands to operate `part`: in front of it, at head height, looking at the region the
    part sweeps (between its closed and half-open state) so the active object stays in view."""
    mid = part.T(0.5 * part.limit)
    c_open = mid[:3, :3] @ part.center + mid[:3, 3]
    target = (part.center + c_open + part.handle) / 3
    # close enough for the arm to reach the handle (the arm hangs from a shoulder beside the camera)
    dist = rng.uniform(0.45, 0.65) if hard else rng.uniform(0.62, 0.85)
    n = part.normal
    lateral = np.cross([0.0, 0.0, 1.0], n)
    base = 0.5 * (part.handle + part.center)
    side, above = rng.uniform(-0.12, 0.12), rng.uniform(0.3, 0.5)
    if hard and rng.random() < 0.3:
        # standing right of the handle and low: the arm (from the right shoulder) crosses the part
        side, above = rng.uniform(0.15, 0.28), rng.uniform(0.12, 0.25)
    pos = base + n * dist + lateral * side  # lateral: the camera's right
    # crouch for low drawers, stand for wall cabinets
    pos[2] = np.clip(max(part.handle[2], target[2]) + above, 0.8, 1.65)
    m = 0.45
    pos[0] = np.clip(pos[0], m, scene.room[0] - m)
    pos[1] = np.clip(pos[1], m, scene.room[1] - m)
    return pos, target


def trajectory(scene: Scene, script: Script, rng: np.random.Generator) -> np.ndarray:
    """(N, 4, 4) T_wc per frame."""
    hard = script.preset == "hard"
    N, fps = script.frames, script.fps
    acts = script.interactions
    pos = np.zeros((N, 3))
    tgt = np.zeros((N, 3))
    views = [viewpoint(scene, scene.parts[a.part], rng, hard) for a in acts]
    if not views:  # no interaction fits: look at the first part
        views = [viewpoint(scene, scene.parts[0], rng, hard)]
    # station i is held from (start_i - settle) to end_i; walk in between
    settle = int(0.3 * fps)
    bounds = [(max(a.start - settle, 0), a.end) for a in acts]
    if not bounds:
        bounds = [(0, N - 1)]
    p0 = views[0][0] + np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0])
    p0[:2] = np.clip(p0[:2], 0.45, scene.room[:2] - 0.45)
    pos[: bounds[0][0] + 1] = (
        p0 + (views[0][0] - p0) * min_jerk(np.arange(bounds[0][0] + 1) / max(bounds[0][0], 1))[:, None]
    )
    tgt[: bounds[0][0] + 1] = views[0][1]
    for i, (s, e) in enumerate(bounds):
        pos[s : e + 1] = views[i][0]
        tgt[s : e + 1] = views[i][1]
        a = acts[i] if acts else None
        if a is not None:
            # follow the handle while the part moves: the person watches the action
            part = scene.parts[a.part]
            for t in range(a.start, a.end + 1):
                T = part.T(script.theta[t, a.part])
                h = T[:3, :3] @ part.handle + T[:3, 3]
                tgt[t] = 0.3 * views[i][1] + 0.7 * h
        nxt = bounds[i + 1][0] if i + 1 < len(bounds) else N
        if i + 1 < len(bounds):
            g = np.arange(e + 1, nxt)
            s_ = min_jerk((g - e) / max(nxt - e, 1))[:, None]
            pos[e + 1 : nxt] = views[i][0] + (views[i + 1][0] - views[i][0]) * s_
            # the head turns ahead of the body
            s2 = min_jerk(np.clip((g - e) / max(0.6 * (nxt - e), 1), 0, 1))[:, None]
            tgt[e + 1 : nxt] = views[i][1] + (views[i + 1][1] - views[i][1]) * s2
            # walking bob
            step = np.linalg.norm(views[i + 1][0] - views[i][0])
            if step > 0.2:
                ph = 2 * np.pi * 1.8 * (g - e) / fps
                pos[e + 1 : nxt, 2] += 0.012 * np.sin(ph) * np.sin(np.pi * (g - e) / (nxt - e))
        else:
            pos[e + 1 :] = views[i][0]
            tgt[e + 1 :] = tgt[e]
    # smooth like a body does, then weight shifts (sway), head rotations and tremor
    pos = gaussian_filter1d(pos, 0.25 * fps, axis=0, mode="nearest")
    tgt = gaussian_filter1d(tgt, (0.12 if hard else 0.2) * fps, axis=0, mode="nearest")
    sway = _band_noise(rng, N, fps, 0.1, 0.4) * (0.03 if hard else 0.02)
    sway[:, 2] *= 0.3
    pos = pos + sway
    head = _band_noise(rng, N, fps, 0.15, 0.7) * np.deg2rad(4.0 if hard else 2.0)
    tremor = _band_noise(rng, N, fps, 3.0, min(8.0, 0.45 * fps)) * np.deg2rad(0.45 if hard else 0.15)
    jitter = _band_noise(rng, N, fps, 2.0, min(6.0, 0.45 * fps)) * (0.002 if hard else 0.0008)
    T = np.zeros((N, 4, 4))
    for t in range(N):
        R = look_at(pos[t], tgt[t], roll=head[t, 2] * 0.5 + tremor[t, 2])
        dR = rot_axis([1, 0, 0], head[t, 0] * 0.6 + tremor[t, 0]) @ rot_axis(
            [0, 1, 0], head[t, 1] + tremor[t, 1]
        )
        T[t, :3, :3] = R @ dR
        T[t, :3, 3] = pos[t] + jitter[t]
        T[t, 3, 3] = 1.0
    return T
