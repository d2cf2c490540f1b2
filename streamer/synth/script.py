"""The interaction schedule: which part is operated when, its joint value θ(t) per frame, and the
phases of the hand (reach, grasp, move with the part, release, leave).

Durations are drawn in seconds and converted with the frame rate, so a 30 fps sequence shows the same
motions as a 15 fps one. The cue of an interaction (matched_cues.csv) spans the frames from the first
reaching motion to the end of leaving: the interval in which a hand detector sees the hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Scene


@dataclass
class Interaction:
    part: int  # index into scene.parts
    start: int  # reach begins (cue start)
    grasp: int  # hand arrives at the pre-grasp pose and closes on the handle
    move_start: int
    move_end: int
    release: int  # hand opens and backs off
    leave: int  # hand starts to leave
    end: int  # hand out of view or resting (cue end), inclusive
    thetas: list[tuple[int, float]]  # (frame, θ) keyframes of the part motion, move_start..move_end
    retract: bool  # False: the hand stays in view after this interaction (hard)


@dataclass
class Script:
    fps: float
    frames: int
    interactions: list[Interaction]
    theta: np.ndarray  # (frames, n_parts) joint value of every part of the scene
    preset: str


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 10s³ − 15s⁴ + 6s⁵ on s ∈ [0, 1]: how people move between two poses."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def _interp_keys(keys: list[tuple[int, float]], n: int, initial: float) -> np.ndarray:
    out = np.full(n, initial, float)
    if not keys:
        return out
    keys = sorted(keys)
    f0, v0 = 0, initial
    for f1, v1 in keys:
        if f1 > f0:
            s = (np.arange(f0, min(f1, n)) - f0) / (f1 - f0)
            out[f0 : min(f1, n)] = v0 + (v1 - v0) * min_jerk(s)
        f0, v0 = f1, v1
    out[min(f0, n) :] = v0
    return out


def _opening(part, rng, hard: bool) -> float:
    """A realistic opening: doors 30-100°, flaps and lids 45-90°, drawers 0.15-0.45 m, panels 0.2-0.5 m."""
    if part.type == "revolute":
        lo, hi = (
            (np.deg2rad(30), np.deg2rad(100))
            if part.name.startswith("door")
            else (np.deg2rad(45), np.deg2rad(90))
        )
        return float(rng.uniform(lo, min(hi, part.limit)))
    lo, hi = (0.15, 0.45) if part.name.startswith("drawer") else (0.2, 0.5)
    hi = min(hi, part.limit)
    return float(rng.uniform(min(lo, hi * 0.8), hi))


def _next_part(scene: Scene, rest: list[int], prev: int | None, centers: np.ndarray, rng) -> int:
    """The next object: near the last one (a short walk) and preferably of the other joint type, so a
    sequence mixes doors, flaps, drawers and sliding panels; random among similar candidates."""
    if prev is None:
        return int(rng.choice(rest))
    walk = np.linalg.norm(centers[rest, :2] - centers[prev, :2], axis=1)
    same = np.array([scene.parts[q].type == scene.parts[prev].type for q in rest])
    cost = walk + 2.5 * same + rng.uniform(0, 0.8, len(rest))
    return int(rest[int(np.argmin(cost))])


def make_script(
    scene: Scene,
    preset: str,
    frames: int,
    fps: float,
    rng: np.random.Generator,
    max_interactions: int | None = None,
) -> Script:
    """3-8 interactions in a 600-frame sequence; a long one (benchmarks) keeps going at the same pace,
    returning to objects once every one has been operated."""
    if max_interactions is None:
        max_interactions = 8 if frames <= 900 * fps / 15 else int(frames / (75 * fps / 15))
    hard = preset == "hard"
    P = len(scene.parts)
    sec = lambda lo, hi: max(1, int(round(rng.uniform(lo, hi) * fps)))  # noqa: E731
    speed = 0.7 if hard else 1.0  # hard: faster motions
    f = sec(1.0, 1.6) if not hard else sec(0.4, 0.8)  # lead-in: the camera looks at the first target
    state = np.zeros(P)
    keys: list[list[tuple[int, float]]] = [[] for _ in range(P)]
    interactions: list[Interaction] = []
    centers = np.array([p.center for p in scene.parts])
    used: list[int] = []
    prev_retract = True
    lo_t, hi_t = int(np.ceil(30 * fps / 15)), int(np.floor(90 * fps / 15))
    while len(interactions) < max_interactions:
        # choose the part: hard repeats the last object sometimes (close what was just opened, reopen)
        if hard and interactions and rng.random() < 0.35:
            k = interactions[-1].part
        else:
            rest = [q for q in range(P) if q not in used]
            if not rest:  # every object has been operated: come back to one (not the last)
                rest = [q for q in range(P) if not interactions or q != interactions[-1].part]
            if not rest:
                break
            k = _next_part(scene, rest, interactions[-1].part if interactions else None, centers, rng)
        part = scene.parts[k]
        # reaching from outside the view, or from the resting pose (shorter)
        reach = max(2, int((sec(0.7, 1.0) if prev_retract else sec(0.4, 0.6)) * speed))
        close = sec(0.25, 0.4)
        if state[k] > 1e-6:
            motion = [0.0]  # it is open: close it
        elif hard or rng.random() < 0.5:
            motion = [_opening(part, rng, hard)]  # open and leave open
        else:
            motion = [_opening(part, rng, hard), 0.0]  # open, pause, close again
        seg_len = [
            max(4, int(sec(1.2, 2.2) * speed * (abs(m - p) / (part.limit * 0.6)) ** 0.3))
            for p, m in zip([state[k], *motion[:-1]], motion, strict=True)
        ]
        hold = sec(0.2, 0.5)
        release = sec(0.25, 0.4)
        retract = not (hard and rng.random() < 0.25)
        leave = sec(0.6, 0.9) if retract else sec(0.3, 0.5)
        total = reach + close + sum(seg_len) + hold * (len(motion) - 1) + release + leave
        if total < lo_t:
            leave += lo_t - total
            total = lo_t
        if total > hi_t:  # too long for one interaction (T_max): drop the return motion
            motion, seg_len = motion[:1], seg_len[:1]
            total = reach + close + seg_len[0] + release + leave
        if total > hi_t:  # still too long: a quicker motion
            seg_len[0] -= total - hi_t
            total = hi_t
        if f + total + 1 > frames:
            break
        start = f
        grasp = start + reach
        move_start = grasp + close
        t = move_start
        tk: list[tuple[int, float]] = [(move_start, float(state[k]))]
        for i, (m, L) in enumerate(zip(motion, seg_len, strict=True)):
            if i:
                t += hold
                tk.append((t, tk[-1][1]))
            t += L
            tk.append((t, float(m)))
        move_end = t
        rel = move_end + max(1, release // 2)
        lv = move_end + release
        end = lv + leave
        keys[k] += tk
        state[k] = motion[-1]
        interactions.append(Interaction(k, start, grasp, move_start, move_end, rel, lv, end - 1, tk, retract))
        if k not in used:
            used.append(k)
        prev_retract = retract
        # the gap: hand absent (or resting in view), the camera walks to the next viewpoint
        gap = sec(1.4, 2.8) if not hard else (sec(0.5, 1.5) if retract else sec(0.3, 0.8))
        f = end + gap
    theta = (
        np.stack([_interp_keys(keys[k], frames, 0.0) for k in range(P)], 1) if P else np.zeros((frames, 0))
    )
    return Script(fps, frames, interactions, theta, preset)
