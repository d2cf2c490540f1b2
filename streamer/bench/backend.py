"""Back-end benchmark (`backend` figures): iSAM2 per chunk vs. re-solving the batch problem per chunk.

Also holds the synthetic world-track generator the back-end's tests and this benchmark share: a door
or drawer with rigid points on it, point noise, outlier tracks, partial visibility and late tracks, in
a random world pose.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from estimator.geometry import so3_exp
from estimator.graph import motion
from estimator.types import PRISMATIC, REVOLUTE, WorldTracks


@dataclass
class Problem:
    tracks: WorldTracks
    kind: str
    axis: np.ndarray  # world
    origin: np.ndarray  # world, a point on the axis
    thetas: np.ndarray  # (T,) true θ per row
    inlier: np.ndarray  # (N,) bool: tracks on the part
    new_cols_at: np.ndarray  # (N,) row at which a column first appears in the stream (backward-filled)


def _random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return so3_exp(2 * np.arccos(np.clip(q[3], -1, 1)) * q[:3] / max(np.linalg.norm(q[:3]), 1e-12))


def make_problem(
    rng: np.random.Generator,
    kind: str,
    frames: int = 60,
    points: int = 60,
    sigma: float = 0.005,
    outlier_frac: float = 0.2,
    opening: float | None = None,
    partial: bool = True,
    late_frac: float = 0.3,
) -> Problem:
    """A random interaction. Revolute: a door panel (0.3–0.8 m wide) hinged on one edge, opened by
    `opening` rad (default 15°–90°); prismatic: a drawer front pulled `opening` m (default 8–40 cm).
    θ follows a smooth ease-in-out, sometimes with a partial return. Outlier tracks are static points
    wrongly kept, drifting tracks and tracks that jump to another surface."""
    T, N = frames, points
    # Part points in the part frame: x across (0 at the hinge), y up, z small relief.
    if kind == REVOLUTE:
        width = rng.uniform(0.3, 0.8)
        pts = np.column_stack(
            [rng.uniform(0.05, width, N), rng.uniform(-0.4, 0.4, N), rng.normal(0, 0.01, N)]
        )
        axis_p, q_p = np.array([0.0, 1.0, 0.0]), np.zeros(3)
        rng_th = opening if opening is not None else np.deg2rad(rng.uniform(15, 90))
    else:
        pts = np.column_stack(
            [rng.uniform(-0.25, 0.25, N), rng.uniform(-0.1, 0.1, N), rng.normal(0, 0.01, N)]
        )
        axis_p, q_p = np.array([0.0, 0.0, 1.0]), np.zeros(3)
        rng_th = opening if opening is not None else rng.uniform(0.08, 0.40)
    s = np.linspace(0, 1, T)
    prof = 0.5 - 0.5 * np.cos(np.pi * np.clip(s * rng.uniform(1.0, 1.3), 0, 1))
    if rng.random() < 0.3:  # open, then partly close again
        prof = np.where(s < 0.7, 0.5 - 0.5 * np.cos(np.pi * s / 0.7), 1 - 0.3 * (s - 0.7) / 0.3)
    th = rng_th * prof
    # Random world pose of the part frame at θ = 0, 1–3 m from the world origin.
    R_w = _random_rotation(rng)
    t_w = rng.normal(size=3)
    t_w = t_w / np.linalg.norm(t_w) * rng.uniform(1.0, 3.0)
    S = motion(kind, axis_p, q_p, th)  # in the part frame
    P_world = np.einsum("tij,nj->tni", S[:, :3, :3], pts) + S[:, None, :3, 3]
    P_world = P_world @ R_w.T + t_w
    axis_w, origin_w = R_w @ axis_p, R_w @ q_p + t_w
    p = P_world + rng.normal(0, sigma, P_world.shape)
    inlier = np.ones(N, bool)
    n_out = int(round(outlier_frac * N))
    out_idx = rng.choice(N, n_out, replace=False)
    for j in out_idx:
        inlier[j] = False
        mode = rng.integers(3)
        if mode == 0:  # a static point kept as dynamic
            p[:, j] = P_world[0, j] + rng.normal(0, sigma, (T, 3))
        elif mode == 1:  # drifting track
            p[:, j] = P_world[:, j] + np.cumsum(rng.normal(0, 0.004, (T, 3)), 0)
        else:  # jumps to another surface at a random frame and stays there
            k = rng.integers(T // 4, 3 * T // 4)
            p[k:, j] = P_world[k, j] + rng.normal(0, 0.05, 3) + rng.normal(0, sigma, (T - k, 3))
    vis = np.ones((T, N), bool)
    if partial:
        for j in range(N):
            if rng.random() < 0.4:  # visible on an interval only
                ln = rng.integers(max(T // 3, 5), T + 1)
                st = rng.integers(0, T - ln + 1)
                vis[:, j] = False
                vis[st : st + ln, j] = True
        vis &= rng.random((T, N)) > 0.05
        vis[: max(2, T // 10), : max(8, N // 3)] = True  # the anchor rows see enough of the part
    # Late queries: columns that enter the stream after the first chunk, their earlier rows backfilled.
    new_cols_at = np.zeros(N, int)
    n_late = int(late_frac * N)
    if n_late:
        new_cols_at[N - n_late :] = np.sort(rng.integers(0, T, n_late))
    p_w = np.where(vis[..., None], p, np.nan)
    tracks = WorldTracks(
        segment_id=0,
        frames=np.arange(T) + 100,
        p_w=p_w,
        visible=vis,
        track_ids=np.arange(N),
        dynamic=np.ones(N, bool),
    )
    return Problem(tracks, kind, axis_w, origin_w, th, inlier, new_cols_at)


def stream(problem: Problem, step: int = 8):
    """Yield (WorldTracks so far, stream frame) as the pipeline would every `step` frames: rows grow,
    columns appear when their query is added, with their earlier rows filled (backward tracking)."""
    tr = problem.tracks
    T = len(tr.frames)
    ends = list(range(step, T, step)) + [T]
    for end in ends:
        # Late columns sit at the end in order of appearance, so the arrays only grow.
        cols = np.flatnonzero(problem.new_cols_at < end)
        yield (
            WorldTracks(
                segment_id=tr.segment_id,
                frames=tr.frames[:end],
                p_w=tr.p_w[:end][:, cols],
                visible=tr.visible[:end][:, cols],
                track_ids=tr.track_ids[cols],
                dynamic=tr.dynamic[cols],
            ),
            int(tr.frames[end - 1]),
        )


def backend_bench(lengths=(30, 90, 300, 900), points: int = 60, seed: int = 0, step: int = 8) -> dict:
    """Total back-end time over an interaction of each length: iSAM2 updates per chunk (the online
    SegmentEstimator.update) vs. re-solving the whole graph with LM at every chunk (warm-started from
    the previous solution, which favours the batch side). `update_ms` is the per-update latency of the
    online path on the longest run, with `points` tracks: wall time (`median`, `p95`) and the process's
    CPU time (`cpu_median`, `cpu_p95`), which is what the wall time would be on an idle machine; the
    2-core machine these run on is often shared, and then only the CPU figure is comparable."""
    from estimator.backend import SegmentEstimator
    from estimator.config import GraphConfig

    out: dict = {}
    per_update, per_update_cpu = [], []
    for L in lengths:
        rng = np.random.default_rng(seed + L)
        prob = make_problem(rng, REVOLUTE, frames=L, points=points, sigma=0.005, outlier_frac=0.0,
                            opening=np.deg2rad(60), partial=False, late_frac=0.0)
        est = SegmentEstimator(GraphConfig(), 0)
        t_inc = t_batch = c_inc = c_batch = 0.0
        times, cpu = [], []
        for tracks, frame in stream(prob, step):
            t0, c0 = time.perf_counter(), time.process_time()
            est.update(tracks, frame)
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            t_inc += dt
            c_inc += dc
            times.append(dt)
            cpu.append(dc)
            if est._graphs is not None:
                # Batch baseline: the same graph, every factor relinearised, solved by LM to convergence.
                for g in est._graphs.values():
                    t0, c0 = time.perf_counter(), time.process_time()
                    g.solve_batch(max_iterations=50)
                    t_batch += time.perf_counter() - t0
                    c_batch += time.process_time() - c0
        out[str(L)] = {"incremental_s": t_inc, "batch_s": t_batch, "ratio": t_batch / max(t_inc, 1e-12),
                       "incremental_cpu_s": c_inc, "batch_cpu_s": c_batch,
                       "cpu_ratio": c_batch / max(c_inc, 1e-12)}
        if L == max(lengths):
            per_update, per_update_cpu = times, cpu
    ms = np.array(per_update) * 1000.0
    cms = np.array(per_update_cpu) * 1000.0
    out["update_ms"] = {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95)),
                        "cpu_median": float(np.median(cms)), "cpu_p95": float(np.percentile(cms, 95)),
                        "frames": int(max(lengths)), "points": int(points)}
    return out


__all__ = ["Problem", "backend_bench", "make_problem", "stream", "PRISMATIC", "REVOLUTE"]
