"""Trajectory accuracy (ATE, ATE-rot, RPE) and the world-frame alignment used to score results on
estimated poses.

An odometry provider's world is its own: the first camera pose anchors it (at the first ground-truth
pose when one is given, else at identity), so it agrees with the ground-truth world only up to the
drift of that first frame. Evaluation therefore registers the estimated world to the ground-truth world
with one rigid SE(3) transform fitted over the whole trajectory, as the paper registers DROID-SLAM maps
before scoring, and the same transform carries the articulation axes and origins estimated in the
odometry world into the ground-truth world (`axis_to_gt`).

Two alignments, for two uses:
- `align_se3` (Umeyama on camera centres) is the textbook ATE alignment (TUM RGB-D benchmark): ATE is
  reported after it, comparable with published figures.
- `align_poses` (full poses: the chordal mean of the frame-wise rotations R_gt R_estᵀ, then the
  translation) is the one evaluation uses to carry axes. An axis direction is only as good as the
  alignment's rotation. From centres alone that rotation is poorly conditioned on a handheld path: the
  camera sweeps a metre or two, mostly along one direction, so centimetres of position error tilt the
  fit by degrees, and the rotation about a (nearly) straight path's line is not observed at all. Every
  frame's orientation observes the whole rotation directly, so averaging them is well conditioned
  whatever the path's shape, and it is the rotation the estimated axes were expressed in.
`ate_rot` is the camera orientation error after `align_poses`: the error that tilts estimated axes.

Rows that are unknown (NaN, e.g. frames the provider could not track) are left out of every figure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator.geometry import project_to_so3, se3_inv, umeyama


@dataclass
class AteResult:
    rmse: float  # m, camera-centre error after alignment
    mean: float
    median: float
    max: float
    path_length: float  # m, ground-truth camera path over the frames scored
    frames: int  # frames scored (both poses known)
    T_gt_est: np.ndarray  # (4, 4) the alignment: p_gt ≈ T_gt_est · p_est

    @property
    def percent(self) -> float:
        """RMSE as a percentage of the ground-truth path length."""
        return 100.0 * self.rmse / self.path_length if self.path_length > 0 else float("nan")


@dataclass
class RpeResult:
    trans_rmse: float  # m per `delta` frames
    rot_rmse_deg: float  # degrees per `delta` frames
    delta: int
    pairs: int


def _known(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    return np.isfinite(T.reshape(len(T), -1)).all(axis=1)


def path_length(T: np.ndarray) -> float:
    """Length of the polyline through the known camera centres (m)."""
    T = np.asarray(T, dtype=float)
    c = T[_known(T), :3, 3]
    return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) if len(c) > 1 else 0.0


def _paired(T_est, T_gt, who: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both trajectories as float arrays and the mask of frames known in both (at least one)."""
    T_est, T_gt = np.asarray(T_est, dtype=float), np.asarray(T_gt, dtype=float)
    if T_est.shape != T_gt.shape:
        raise ValueError(f"{who}: shapes differ, {T_est.shape} vs {T_gt.shape}")
    ok = _known(T_est) & _known(T_gt)
    if ok.sum() < 1:
        raise ValueError(f"{who}: no frame has both an estimated and a ground-truth pose")
    return T_est, T_gt, ok


def align_se3(T_est: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """T_gt_est (4, 4), the rigid transform that best maps estimated camera centres onto ground truth.

    Scale is fixed at 1: a depth camera measures metric scale, and a scale fit would hide scale drift.
    Needs ≥ 3 frames with both poses known; with a (near-)collinear path the rotation about the path's
    line is not observable from centres alone, so then the orientation of the frames is used instead.
    """
    T_est, T_gt, ok = _paired(T_est, T_gt, "align_se3")
    p_est, p_gt = T_est[ok, :3, 3], T_gt[ok, :3, 3]
    spread = np.linalg.svd(p_gt - p_gt.mean(0), compute_uv=False) if len(p_gt) >= 3 else np.zeros(3)
    if not (len(p_gt) >= 3 and spread[1] > 1e-3 * max(spread[0], 1e-9) and spread[1] > 1e-4):
        return align_poses(T_est, T_gt)  # centres alone leave a rotation free: use the orientations
    R, t, _ = umeyama(p_est, p_gt, with_scale=False)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def align_poses(T_est: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """T_gt_est (4, 4) from the full poses: R = argmin Σ‖R_gt,i − R R_est,i‖²_F (the chordal L2 mean of
    R_gt,i R_est,iᵀ, the SVD projection of their sum), then t = mean(p_gt,i − R p_est,i), the least
    squares translation for that R. Well conditioned for any path shape (see the module docstring);
    needs one frame with both poses known. Scale is fixed at 1 (metric depth)."""
    T_est, T_gt, ok = _paired(T_est, T_gt, "align_poses")
    R = project_to_so3(np.einsum("nij,nkj->ik", T_gt[ok, :3, :3], T_est[ok, :3, :3]))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (T_gt[ok, :3, 3] - T_est[ok, :3, 3] @ R.T).mean(0)
    return T


@dataclass
class RotResult:
    rmse_deg: float  # camera orientation error after alignment, degrees
    median_deg: float
    max_deg: float
    frames: int
    T_gt_est: np.ndarray


def ate_rot(T_est: np.ndarray, T_gt: np.ndarray, T_gt_est: np.ndarray | None = None) -> RotResult:
    """Absolute camera orientation error ∠(R_gt,i, R R_est,i) after the full-pose alignment
    (`align_poses`, unless `T_gt_est` is given): the tilt that estimated axes inherit."""
    T_est, T_gt = np.asarray(T_est, dtype=float), np.asarray(T_gt, dtype=float)
    T_gt_est = align_poses(T_est, T_gt) if T_gt_est is None else np.asarray(T_gt_est, dtype=float)
    ok = _known(T_est) & _known(T_gt)
    E = np.einsum("ij,njk,nlk->nil", T_gt_est[:3, :3], T_est[ok, :3, :3], T_gt[ok, :3, :3])
    cos = np.clip((np.trace(E, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    deg = np.degrees(np.arccos(cos))
    return RotResult(float(np.sqrt(np.mean(deg**2))), float(np.median(deg)), float(deg.max()), int(ok.sum()),
                     T_gt_est)


def ate(T_est: np.ndarray, T_gt: np.ndarray, align: bool = True) -> AteResult:
    """Absolute trajectory error of camera centres, after SE(3) alignment unless `align` is False."""
    T_est, T_gt = np.asarray(T_est, dtype=float), np.asarray(T_gt, dtype=float)
    T_gt_est = align_se3(T_est, T_gt) if align else np.eye(4)
    ok = _known(T_est) & _known(T_gt)
    p_est = T_est[ok, :3, 3] @ T_gt_est[:3, :3].T + T_gt_est[:3, 3]
    err = np.linalg.norm(p_est - T_gt[ok, :3, 3], axis=1)
    return AteResult(
        rmse=float(np.sqrt(np.mean(err**2))),
        mean=float(err.mean()),
        median=float(np.median(err)),
        max=float(err.max()),
        path_length=path_length(T_gt[ok]),
        frames=int(ok.sum()),
        T_gt_est=T_gt_est,
    )


def rpe(T_est: np.ndarray, T_gt: np.ndarray, delta: int = 1) -> RpeResult:
    """Relative pose error over `delta` frames: E_i = (Q_i⁻¹ Q_{i+Δ})⁻¹ (P_i⁻¹ P_{i+Δ}) (Sturm et al.).

    Independent of the world frame, so no alignment. Pairs with an unknown pose are skipped.
    """
    T_est, T_gt = np.asarray(T_est, dtype=float), np.asarray(T_gt, dtype=float)
    if delta < 1:
        raise ValueError("rpe: delta must be >= 1")
    ok = _known(T_est) & _known(T_gt)
    i = np.flatnonzero(ok[:-delta] & ok[delta:]) if len(ok) > delta else np.zeros(0, int)
    if len(i) == 0:
        return RpeResult(float("nan"), float("nan"), delta, 0)
    d_est = se3_inv(T_est[i]) @ T_est[i + delta]
    d_gt = se3_inv(T_gt[i]) @ T_gt[i + delta]
    E = se3_inv(d_gt) @ d_est
    trans = np.linalg.norm(E[:, :3, 3], axis=1)
    cos = np.clip((np.trace(E[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    rot = np.degrees(np.arccos(cos))
    return RpeResult(float(np.sqrt(np.mean(trans**2))), float(np.sqrt(np.mean(rot**2))), delta, len(i))


def axis_to_gt(T_gt_est: np.ndarray, axis: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An articulation axis (direction, point on it) from the estimated world into the ground-truth world.

    Directions rotate only; points take the full rigid transform.
    """
    T = np.asarray(T_gt_est, dtype=float)
    a = T[:3, :3] @ np.asarray(axis, dtype=float)
    o = T[:3, :3] @ np.asarray(origin, dtype=float) + T[:3, 3]
    return a, o


def twist_to_gt(T_gt_est: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """A world-frame twist ξ = (ω, v) from the estimated world into the ground-truth world (adjoint map)."""
    T = np.asarray(T_gt_est, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    w, v = np.asarray(twist[:3], dtype=float), np.asarray(twist[3:], dtype=float)
    w2 = R @ w
    return np.concatenate([w2, R @ v + np.cross(t, w2)])


def per_map(T_est: np.ndarray, T_gt: np.ndarray, maps: np.ndarray) -> list[dict]:
    """ATE (after SE(3) alignment; m and % of the path) and ATE-rot (after the full-pose alignment) of
    each map's frames, each map aligned on its own: maps are not registered to each other. T_est and
    T_gt are (N, 4, 4) with NaN where unknown, maps (N,) with -1 where unknown. A map with fewer than 3
    frames with both poses gets no figures (None): too few to align."""
    T_est, T_gt, maps = np.asarray(T_est, float), np.asarray(T_gt, float), np.asarray(maps)
    out = []
    for m in np.unique(maps[maps >= 0]):
        T_m = np.where((maps == m)[:, None, None], T_est, np.nan)
        n = int((_known(T_m) & _known(T_gt)).sum())
        row = {"map": int(m), "frames": int((maps == m).sum()), "ate_m": None, "ate_percent": None,
               "ate_rot_deg": None}
        if n >= 3:
            a = ate(T_m, T_gt)
            row.update(ate_m=a.rmse, ate_percent=a.percent, ate_rot_deg=ate_rot(T_m, T_gt).rmse_deg)
        out.append(row)
    return out

