"""Articulation from relative part poses (step 8; the estimator of Buchanan et al. 2024 that ArtiPoint uses).

Given part poses T_m (relative poses A_T_m in the back-end, or any trajectory T_wp for `fit_poses`),
both constrained 1-DoF models are fitted as factor graphs (estimator.graph's cost, solved in batch by
estimator.batch_lm):
  revolute   T_m = L·Rz(θ_m)·L⁻¹·B   (4 + 6 + M−1 parameters)
  prismatic  T_m = Trans(θ_m d)·B    (2 + 6 + M−1 parameters)
each initialised in closed form (principal axis of the relative rotation vectors / of the positions,
least-squares axis point), refined with LM, and the type chosen by BIC — robust χ² in units of the
estimated noise plus (#parameters)·ln(#observations) — rather than a threshold on ‖ω‖: a revolute
model can mimic a drawer with a huge radius, and only the complexity term says the 2 extra parameters
are not worth it. The direction block of the joint's marginal covariance gives `axis_sigma_deg`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator import batch_lm
from estimator.config import GraphConfig
from estimator.geometry import se3_inv, so3_log
from estimator.graph import GraphNoise, JointParams, residuals
from estimator.types import PRISMATIC, REVOLUTE, JointEstimate

_MIN_POSES = 3
MAX_LM_ITERATIONS = 10
NOISE_PASSES = 5  # fit ↔ re-estimate the rotation / translation noise, until it settles


def line_frame(axis: np.ndarray, point: np.ndarray) -> np.ndarray:
    """A pose whose z-axis is `axis` and whose origin is `point` (the revolute joint's L)."""
    z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    h = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(h, z)
    x /= np.linalg.norm(x)
    L = np.eye(4)
    L[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    L[:3, 3] = point
    return L


def _principal(X: np.ndarray) -> np.ndarray:
    """Unit principal direction of the rows of X (uncentred second moment)."""
    _, _, Vt = np.linalg.svd(X, full_matrices=False)
    return Vt[0]


def closed_form(kind: str, T: np.ndarray, a: int, anchor_point: np.ndarray):
    """Initial (J0, B0, θ0) for poses T (M,4,4) with frame index a as θ = 0.

    Revolute: the world-frame relative motions M_m = T_m·T_a⁻¹ are rotations about one line, so their
    rotation vectors are θ_m·ω (axis = their principal direction) and their translations satisfy
    (I − R_m) q = t_m for any point q on the axis (solved in least squares, then slid along the axis
    to the point nearest `anchor_point`). Prismatic: the positions move along d by θ_m.
    """
    M_rel = T @ se3_inv(T[a])
    if kind == REVOLUTE:
        r = np.array([so3_log(R) for R in M_rel[:, :3, :3]])
        w = _principal(r) if np.linalg.norm(r) > 1e-12 else np.array([0.0, 0.0, 1.0])
        theta = r @ w
        A = (np.eye(3)[None] - M_rel[:, :3, :3]).reshape(-1, 3)
        b = M_rel[:, :3, 3].reshape(-1)
        # Rows with θ ≈ 0 carry no information on q; lstsq's minimum norm handles the null space ω.
        q, *_ = np.linalg.lstsq(A, b, rcond=1e-8)
        q = q + w * np.dot(w, np.asarray(anchor_point) - q)
        if not np.all(np.isfinite(q)) or np.linalg.norm(q - anchor_point) > 1e3:
            q = np.asarray(anchor_point, dtype=float) + 1e3 * np.cross(w, _principal(M_rel[:, :3, 3] + 1e-12))
        return line_frame(w, q), T[a].copy(), theta
    dp = T[:, :3, 3] - T[a, :3, 3]
    d = _principal(dp - dp.mean(0)) if np.linalg.norm(dp) > 1e-12 else np.array([1.0, 0.0, 0.0])
    return d, T[a].copy(), dp @ d


@dataclass
class ModelFit:
    kind: str
    params: JointParams
    rho2: float  # robust χ² (2·Huber ρ summed over frames) in units of the factors' information
    num_params: int

    def bic(self, n_obs: float) -> float:
        return self.rho2 + self.num_params * np.log(max(n_obs, 2.0))


def robust_chi2(e: np.ndarray, Lam: np.ndarray, huber_k: float | None) -> float:
    """Σ_m 2ρ(r_m), r_m = √(e_mᵀΛ_m e_m), with Huber's ρ (plain χ² when huber_k is None)."""
    r2 = np.einsum("mi,mij,mj->m", e, Lam, e)
    if not huber_k:
        return float(r2.sum())
    r = np.sqrt(np.maximum(r2, 0.0))
    k = huber_k
    return float(np.where(r <= k, r2, 2 * k * r - k * k).sum())


def num_params(kind: str, M: int) -> int:
    return (4 if kind == REVOLUTE else 2) + 6 + (M - 1)


def fit_model(
    kind: str,
    frames: np.ndarray,
    Z: np.ndarray,
    Lam: np.ndarray,
    a: int,
    anchor_point: np.ndarray,
    noise: GraphNoise,
    init: JointParams | None = None,
    max_iterations: int = 50,
    rel_tol: float = 1e-8,
) -> ModelFit:
    """Batch fit of one joint type to pose summaries (Z_m, Λ_m); `a` indexes the θ = 0 frame. The
    graph's cost, twist prior about the initial joint included, solved by `batch_lm`; the axis
    covariance comes with it."""
    if init is not None and init.kind == kind:
        J0 = init.L if kind == REVOLUTE else init.d
        B0 = init.B
        th0 = np.interp(frames, init.frames, init.thetas) if len(init.frames) > 1 else np.zeros(len(frames))
    else:
        J0, B0, th0 = closed_form(kind, Z, a, anchor_point)
    p = batch_lm.solve(kind, Z, Lam, th0, J0, B0, a, noise.theta_sigma, noise.huber_k, max_iterations=max_iterations,
                       rel_tol=rel_tol, twist_sigma=noise.twist_sigma)
    p.frames = np.asarray(frames)
    rho2 = robust_chi2(residuals(p, Z), Lam, noise.huber_k)
    return ModelFit(kind, p, rho2, num_params(kind, len(frames)))


def revolute_radius(p: JointParams, centre: np.ndarray) -> float:
    """Distance from `centre` (the tracked points' centroid) to the revolute axis line."""
    w, q = p.L[:3, 2], p.L[:3, 3]
    r = np.asarray(centre, dtype=float) - q
    return float(np.linalg.norm(r - np.dot(r, w) * w))


def select(fits: dict[str, ModelFit], n_obs: float, min_swing: float = 0.0, *, centre: np.ndarray | None = None,
           swing_radius: float = 0.0, max_radius: float = 0.0, hand: str | None = None) -> str:
    """The joint type with the lower BIC; a revolute joint yields to the prismatic fit when its axis lies
    further than `max_radius` from `centre` (the tracked points' centroid; 0: no limit), or when it
    swings less than `min_swing` rad over the segment, unless it is spared: by `hand`, the type whose
    locus the hand's grasp point follows further (estimator.handcue.followed_by_hand), where the hand
    tells, else by its axis lying within `swing_radius` of `centre`. Over a small swing a wide arc is
    nearly a line, and a few degrees of spurious rotation — odometry error, tracks drifting on the part
    — then make a drawer "revolute" about an axis metres away (a pull of travel d read as a swing Δθ puts
    it d/Δθ away). A hinge lies on the part's edge, so a small swing about a near axis is usually a real
    one; but a drawer's short pull read with a few degrees of rotation also puts the axis within a metre,
    and the hand, which goes on pulling after the tracks are lost, tells the two apart. The points of a
    furniture door, lid or flap lie within its width of the hinge: an axis further away than any such
    part is wide is a drawer's pull read as an arc, whatever the swing."""
    kind = min(fits, key=lambda k: fits[k].bic(n_obs))
    if kind != REVOLUTE or PRISMATIC not in fits:
        return kind
    radius = revolute_radius(fits[kind].params, centre) if centre is not None else None
    if max_radius > 0 and radius is not None and radius > max_radius:
        return PRISMATIC
    th = np.asarray(fits[kind].params.thetas, dtype=float)
    if hand is not None:
        near = hand == REVOLUTE
    else:
        near = swing_radius > 0 and radius is not None and radius <= swing_radius
    if min_swing > 0 and len(th) and np.ptp(th) < min_swing and not near:
        return PRISMATIC
    return kind


def to_estimate(
    fit: ModelFit,
    anchor_point: np.ndarray,
    offset: np.ndarray | None = None,
    frame: int = -1,
    num_tracks: int = 0,
    thetas: np.ndarray | None = None,
) -> JointEstimate:
    """A JointEstimate from a fit in the graph frame. `offset` translates the graph frame to the output
    frame (the anchor frame A has world orientation and origin c). The axis sign is chosen so that the
    largest |θ| is positive (opening = positive θ); the origin is the point on the axis nearest the
    anchor (prismatic: the anchor itself)."""
    p = fit.params
    off = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
    axis = p.axis / np.linalg.norm(p.axis)
    th = p.thetas if thetas is None else np.asarray(thetas, dtype=float)
    sign = 1.0
    if len(th) and th[np.argmax(np.abs(th))] < 0:
        sign = -1.0
    axis, th = sign * axis, sign * th
    anchor = np.asarray(anchor_point, dtype=float)
    if fit.kind == REVOLUTE:
        q = p.point
        origin_g = q + axis * np.dot(axis, anchor - q)
        origin = origin_g + off
        twist = np.concatenate([axis, -np.cross(axis, origin)])
    else:
        origin = anchor + off
        twist = np.concatenate([np.zeros(3), axis])
    C = p.dir_cov
    sigma = float(np.rad2deg(np.sqrt(np.trace(C)))) if np.all(np.isfinite(C)) else float("nan")
    return JointEstimate(
        type=fit.kind,
        axis=axis,
        origin=origin,
        twist=twist,
        thetas=th,
        axis_sigma_deg=sigma,
        num_tracks=num_tracks,
        frame=frame,
    )


def _pose_information(sig_r: float, sig_t: float, M: int) -> np.ndarray:
    lam = np.diag([1 / sig_r**2] * 3 + [1 / sig_t**2] * 3)
    return np.tile(lam, (M, 1, 1))


def _robust_sigma(x: np.ndarray, floor: float) -> float:
    """1.4826·MAD of residual components about zero: a noise scale that ignores outlier poses."""
    return max(1.4826 * float(np.median(np.abs(x))), floor)


def fit_poses(T_wp: np.ndarray, cfg: GraphConfig | None = None) -> JointEstimate:
    """The articulation of a part-pose trajectory T_wp (N,4,4); axis, origin and twist in the input frame.

    θ is relative to the first pose; the origin is the point on the axis nearest the first position.
    Pose noise is estimated separately for rotation and translation from the better model's residuals,
    first of the closed-form fits, then of each pass's (the relative weighting decides the accuracy on
    real data), with Huber kernels on the pose factors against outlier poses. Both models are solved by
    `batch_lm`, the graph's cost without GTSAM's per-factor Python calls. Raises ValueError on too few
    poses or no motion.
    """
    cfg = cfg or GraphConfig()
    T = np.asarray(T_wp, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"fit_poses: expected (N,4,4) poses, got shape {T.shape}")
    if len(T) < _MIN_POSES:
        raise ValueError(f"fit_poses: need at least {_MIN_POSES} poses, got {len(T)}")
    if not np.all(np.isfinite(T)):
        raise ValueError("fit_poses: poses contain NaN or inf")
    M = len(T)
    rel = T @ se3_inv(T[0])
    rot = max(np.linalg.norm(so3_log(R)) for R in rel[:, :3, :3])
    trans = float(np.max(np.linalg.norm(rel[:, :3, 3], axis=1)))
    trans_abs = float(np.max(np.linalg.norm(T[:, :3, 3] - T[0, :3, 3], axis=1)))
    if rot < 1e-9 and trans_abs < 1e-9 and trans < 1e-9:
        raise ValueError("fit_poses: the poses do not move")
    frames = np.arange(M)
    anchor = T[0, :3, 3].copy()
    noise = GraphNoise(
        twist_sigma=None, theta_sigma=np.deg2rad(cfg.theta_prior_sigma_deg), huber_k=cfg.huber_k
    )
    # The first weighting from the closed-form fits' residuals: the LM passes then start near the noise
    # level they settle at, and the second one usually confirms it.
    inits = {k: _closed_form_params(k, T, anchor, frames) for k in (REVOLUTE, PRISMATIC)}
    sig_r, sig_t = _noise_scales([residuals(p, T) for p in inits.values()])
    fits: dict[str, ModelFit] = {}
    for _ in range(NOISE_PASSES):
        Lam = _pose_information(sig_r, sig_t, M)
        # A revolute model on a drawer walks off towards an infinite radius (its χ² only approaches
        # the prismatic one): a bounded number of LM steps is enough for the comparison.
        fits = {k: _fit_batch(T, Lam, noise, fits[k].params if fits else inits[k]) for k in (REVOLUTE, PRISMATIC)}
        new_r, new_t = _noise_scales([residuals(f.params, T) for f in fits.values()])
        if np.isclose(new_r, sig_r, rtol=0.05) and np.isclose(new_t, sig_t, rtol=0.05):
            break
        sig_r, sig_t = new_r, new_t
    # σ was estimated from fitted residuals, which are smaller than the noise by the fitted degrees of
    # freedom: rescale χ² by (n − p)/n of the larger model before the BIC comparison.
    n = 6 * M
    dof = max(n - num_params(REVOLUTE, M), 1) / n
    for f in fits.values():
        f.rho2 *= dof
    kind = select(fits, n, np.radians(cfg.min_revolute_swing_deg), centre=anchor, swing_radius=cfg.swing_prior_radius)
    return to_estimate(fits[kind], anchor)


def _fit_batch(T: np.ndarray, Lam: np.ndarray, noise: GraphNoise, init: JointParams) -> ModelFit:
    """One joint type fitted to the poses T from `init` (batch_lm: the graph's cost, vectorised)."""
    J0 = init.L if init.kind == REVOLUTE else init.d
    p = batch_lm.solve(init.kind, T, Lam, init.thetas, J0, init.B, 0, noise.theta_sigma, noise.huber_k,
                       max_iterations=MAX_LM_ITERATIONS, rel_tol=1e-5)
    return ModelFit(init.kind, p, robust_chi2(residuals(p, T), Lam, noise.huber_k), num_params(init.kind, len(T)))


def _closed_form_params(kind: str, T: np.ndarray, anchor: np.ndarray, frames: np.ndarray) -> JointParams:
    J0, B0, th0 = closed_form(kind, T, 0, anchor)
    L, d = (J0, None) if kind == REVOLUTE else (None, J0)
    return JointParams(kind, L, d, B0, frames, th0)


def _noise_scales(e: list[np.ndarray]) -> tuple[float, float]:
    """(σ_rot, σ_trans) of pose residuals (M, 6), each component's from the model that explains it best:
    under a poor weighting a revolute model trades translation residual for rotation residual, and
    taking both scales from it would tilt the comparison towards it. Floors keep the information finite
    on noise-free input; the clipped ratio bounds the weighting."""
    new_r = min(_robust_sigma(x[:, :3], 1e-7) for x in e)
    new_t = min(_robust_sigma(x[:, 3:], 1e-7) for x in e)
    return float(np.clip(new_r, new_t * 1e-2, new_t * 1e2)), new_t
