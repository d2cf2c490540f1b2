"""Ties scene, script, camera, hand, renderer, sensor and writer together, frame by frame."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from streamer.outputs import writing

from . import HARD_RULE
from .camera import intrinsics, trajectory
from .geometry import HAND, apply, inv
from .hand import hand_pieces, hand_track, shoulder_and_bend
from .render import Renderer
from .scene import build_scene
from .script import make_script
from .sensor import Sensor, params_for
from .writer import SequenceWriter

log = logging.getLogger("streamer.synth")


def _flow(K, T_prev, T_cur, z: float) -> np.ndarray:
    """Image motion of the centre pixel (at depth z) from the previous frame to this one."""
    c = np.array([K[0, 2], K[1, 2]])
    p_c = np.array([0.0, 0.0, z])
    p_w = T_cur[:3, :3] @ p_c + T_cur[:3, 3]
    q = inv(T_prev)
    p_p = q[:3, :3] @ p_w + q[:3, 3]
    uv = K[:2, :2] @ (p_p[:2] / p_p[2]) + K[:2, 2]
    return c - uv


def run(out: Path, style: str, preset: str, seed: int, frames: int, size, fps: float, progress: bool) -> Path:
    with writing(out):  # overwrites only a sequence it wrote before
        return _render(out, style, preset, seed, frames, size, fps, progress)


def _render(out: Path, style: str, preset: str, seed: int, frames: int, size, fps: float, progress: bool) -> Path:
    hard = preset == "hard"
    rng = np.random.default_rng([seed, 7919, int(hard)])
    scene = build_scene(style, seed, hard)
    script = make_script(scene, preset, frames, fps, rng)
    if len(script.interactions) < 3:
        log.warning(
            "only %d interaction(s) fit in %d frames (3-8 need about 300-600 at 15 fps)",
            len(script.interactions),
            frames,
        )
    T_wc = trajectory(scene, script, rng)
    hands = hand_track(scene, script, T_wc)
    K = intrinsics(*size)
    # the objects of the sequence: parts that are operated, in order of their first interaction
    obj_parts: list[int] = []
    for a in script.interactions:
        if a.part not in obj_parts:
            obj_parts.append(a.part)
    label_of = np.zeros(len(scene.parts) + 3, np.uint8)  # owner -> label (owners shifted by +3)
    for j, k in enumerate(obj_parts):
        label_of[k + 3] = j + 1
    label_of[HAND + 3] = 255
    writer = SequenceWriter(out, K, size, fps, frames)
    renderer = Renderer(scene, K, size)
    sensor = Sensor(params_for(preset), np.array([m.dropout for m in scene.materials]), size, fps, rng)
    stats = np.zeros((frames, len(scene.parts), 3))  # visible px, valid-depth px, px behind the hand
    hand_px = np.zeros(frames, int)
    it = range(frames)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"synth {out.name}", unit="frame", leave=False, disable=None)  # a terminal only
    try:
        for i in it:
            hp = hands[i]
            pieces = None
            if hp is not None:
                s, bend = shoulder_and_bend(T_wc[i])
                pieces = hand_pieces(hp, s, scene.skin, bend)
            r = renderer.render(T_wc[i], script.theta[i], pieces)
            depth = sensor.depth_mm(r.z, r.material, r.cos_in)
            zf = r.z[np.isfinite(r.z)]
            flow = _flow(K, T_wc[i - 1], T_wc[i], float(np.median(zf)) if zf.size else 2.0) if i else None
            rgb = sensor.rgb(r.color, flow)
            labels = label_of[r.owner.astype(np.int64) + 3]
            writer.frame(i, rgb, depth, labels)
            hand_px[i] = int(np.count_nonzero(r.owner == HAND))
            for k in obj_parts:
                m = r.owner == k
                stats[i, k] = (
                    np.count_nonzero(m),
                    np.count_nonzero(m & (depth > 0)),
                    np.count_nonzero(r.behind_hand == k),
                )
        objects = [scene.parts[k] for k in obj_parts]
        cues = [(a.start, a.end, scene.parts[a.part].name) for a in script.interactions]
        meta = _metadata(
            out.name, style, preset, seed, frames, size, fps, scene, script, obj_parts, stats, hand_px
        )
        writer.finish(T_wc, objects, cues, script.theta[:, obj_parts], meta)
        writer.mesh(*scene_mesh(scene, script.theta[0]))
    finally:
        writer.pool.shutdown()  # the frames still being encoded land before `writing` lists the files
    return out


def scene_mesh(scene, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The room and its furniture as one triangle mesh in the world, each part at `thetas` (K,), each
    vertex coloured with its material's mean texture colour: (V, F, colours)."""
    a = scene.atlas
    V, F, C, n = [], [], [], 0
    for piece in scene.pieces:
        if piece.owner == HAND:
            continue
        v = piece.V if piece.owner < 0 else apply(scene.parts[piece.owner].T(thetas[piece.owner]), piece.V)
        x, y = a.origins[scene.materials[piece.material].tex].astype(int)
        color = a.image[y:y + a.size, x:x + a.size].reshape(-1, 3).mean(0)
        V.append(v)
        F.append(piece.F.astype(np.int64) + n)
        C.append(np.broadcast_to(color.round().astype(np.uint8), v.shape))
        n += len(v)
    return np.concatenate(V), np.concatenate(F), np.concatenate(C)


def _metadata(name, style, preset, seed, frames, size, fps, scene, script, obj_parts, stats, hand_px) -> dict:
    min_px = max(20, int(2e-4 * size[0] * size[1]))  # smallest visible hand or part
    acts = script.interactions
    inter = []
    for n, a in enumerate(acts):
        k = a.part
        mv = slice(a.move_start, a.move_end + 1)
        vis, val, hid = stats[mv, k, 0], stats[mv, k, 1], stats[mv, k, 2]
        coverage = float(val.sum() / max(vis.sum(), 1))
        occl = float(np.median(hid / np.maximum(vis + hid, 1)))
        hand_vis = float(np.mean(hand_px[a.start : a.end + 1] >= min_px))
        part_vis = float(np.mean(stats[a.start : a.end + 1, k, 0] >= min_px))
        prev_ok = n == 0 or acts[n - 1].retract
        retracted = bool(a.retract and prev_ok)
        hard = (
            coverage < HARD_RULE["min_depth_coverage"]
            or occl > HARD_RULE["max_hand_occlusion"]
            or hand_vis < HARD_RULE["min_hand_visible"]
            or part_vis < HARD_RULE["min_part_visible"]
            or not retracted
        )
        inter.append(
            {
                "object": scene.parts[k].name,
                "start": int(a.start),
                "end": int(a.end),
                "theta_start": float(script.theta[a.move_start, k]),
                "theta_end": float(script.theta[a.move_end, k]),
                "depth_coverage": round(coverage, 3),
                "hand_occlusion": round(occl, 3),
                "hand_visible": round(hand_vis, 3),
                "part_visible": round(part_vis, 3),
                "retracted": retracted,
                "difficulty": "HARD" if hard else "EASY",
            }
        )
    objs = {}
    for k in obj_parts:
        p = scene.parts[k]
        mine = [d for d in inter if d["object"] == p.name]
        objs[p.name] = {
            "type": p.type,
            "difficulty": "HARD" if any(d["difficulty"] == "HARD" for d in mine) else "EASY",
            "interactions": len(mine),
            "appearance": p.kind,
            "limit": float(p.limit),
        }
    return {
        "sequence": name,
        "generator": "artistream synth",
        "scene": style,
        "preset": preset,
        "seed": int(seed),
        "frames": int(frames),
        "fps": float(fps),
        "size": [int(size[0]), int(size[1])],
        "difficulty_rule": dict(HARD_RULE),
        "objects": objs,
        "interactions": inter,
    }
