"""`fit_poses` on generated pose problems: time per problem and accuracy, the figures to compare with
another pose-level articulation estimator (ripl_articulation) on the same problems.

A problem is a part-pose trajectory T_wp (N, 4, 4), N drawn from 10–60, of a revolute (30–120° opening,
axis through a point within a metre of the origin) or prismatic (10–50 cm travel) joint with a random
axis, each pose perturbed by `noise_deg` of rotation and `noise_m` of translation (per axis, Gaussian)
applied in the part frame. `save_problems` writes them as one .npz for the other estimator.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from estimator.geometry import se3_exp, so3_exp


@dataclass
class PoseProblem:
    kind: str  # "revolute" | "prismatic"
    axis: np.ndarray  # (3,) unit
    origin: np.ndarray  # (3,) a point on the axis (revolute)
    T_wp: np.ndarray  # (N, 4, 4) noisy part poses


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def make_problem(rng: np.random.Generator, noise_deg: float = 2.0, noise_m: float = 0.005) -> PoseProblem:
    n = int(rng.integers(10, 61))
    axis = _unit(rng)
    if rng.random() < 0.5:
        kind, origin = "revolute", rng.uniform(-1.0, 1.0, 3)
        thetas = np.linspace(0.0, np.radians(rng.uniform(30.0, 120.0)), n)
        twist = np.concatenate([axis, -np.cross(axis, origin)])
    else:
        kind, origin = "prismatic", np.zeros(3)
        thetas = np.linspace(0.0, rng.uniform(0.1, 0.5), n)
        twist = np.concatenate([np.zeros(3), axis])
    T0 = np.eye(4)
    T0[:3, :3] = so3_exp(rng.normal(size=3))
    T0[:3, 3] = origin + rng.uniform(-0.5, 0.5, 3)
    T_wp = np.empty((n, 4, 4))
    for i, th in enumerate(thetas):
        E = np.eye(4)
        E[:3, :3] = so3_exp(np.radians(noise_deg) * rng.normal(size=3))
        E[:3, 3] = noise_m * rng.normal(size=3)
        T_wp[i] = se3_exp(twist * th) @ T0 @ E
    return PoseProblem(kind, axis, origin, T_wp)


def make_problems(count: int = 120, seed: int = 0, noise_deg: float = 2.0, noise_m: float = 0.005) -> list[PoseProblem]:
    rng = np.random.default_rng(seed)
    return [make_problem(rng, noise_deg, noise_m) for _ in range(count)]


def save_problems(path, problems: list[PoseProblem]) -> None:
    """One .npz: kinds, axes, origins, and each problem's poses as `T_wp_<i>`."""
    np.savez(path, kinds=np.array([p.kind for p in problems]), axes=np.array([p.axis for p in problems]),
             origins=np.array([p.origin for p in problems]),
             **{f"T_wp_{i}": p.T_wp for i, p in enumerate(problems)})


def axis_error_deg(kind: str, axis: np.ndarray, origin: np.ndarray, p: PoseProblem) -> tuple[float, float]:
    """(axis angle error in degrees, revolute line distance in metres; 0 for prismatic)."""
    cos = abs(float(np.dot(axis, p.axis)))
    err = float(np.degrees(np.arccos(min(cos, 1.0))))
    if p.kind != "revolute":
        return err, 0.0
    c = np.cross(axis, p.axis)
    d = origin - p.origin
    if np.linalg.norm(c) < 1e-6:  # parallel lines
        return err, float(np.linalg.norm(np.cross(d, p.axis)))
    dist = abs(float(d @ c)) / np.linalg.norm(c)
    return err, dist


def bench_fit_poses(count: int = 120, seed: int = 0, cfg=None) -> dict:
    """Each problem through `fit_poses`: wall time (total, median, p95 per problem), type accuracy and
    the axis error of the correctly typed ones."""
    from estimator.joint import fit_poses

    problems = make_problems(count, seed)
    fit_poses(problems[0].T_wp, cfg)  # imports and first-call costs out of the figures
    ms, right, ang, dist = [], 0, [], []
    for p in problems:
        t0 = time.perf_counter()
        j = fit_poses(p.T_wp, cfg)
        ms.append((time.perf_counter() - t0) * 1e3)
        if j.type == p.kind:
            right += 1
            a, d = axis_error_deg(j.type, j.axis, j.origin, p)
            ang.append(a)
            if p.kind == "revolute":
                dist.append(d)
    return {"problems": count, "seed": seed, "total_s": float(np.sum(ms) / 1e3), "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)), "type_accuracy": right / count,
            "axis_err_deg_mean": float(np.mean(ang)) if ang else None,
            "revolute_d_cm_mean": float(np.mean(dist) * 100) if dist else None}
