"""The part-pose graph of graph.py solved in one batch by a vectorised Levenberg–Marquardt, for the
online pass's first solve, the final refinement and `fit_poses`: the same cost, residuals and Jacobians,
without GTSAM's per-factor Python calls.

Each frame m contributes e_m = Log(Z_m⁻¹·S(θ_m)·B) with information Λ_m under a Huber kernel on the
whitened norm r_m = √(e_mᵀΛ_m e_m), and θ_m a prior of σ_θ about its initial value. The gauge is removed
from the unknowns instead of pinned by tight priors: θ of the anchor frame is 0, and of the revolute line
frame L only the four tangent directions that move the axis are solved (spin about and slide along its
own z-axis move nothing). B's very weak prior in graph.py (σ = 10) is left out. The optional twist prior
(graph.py's `twist_sigma`) holds the joint's free directions near its initial value: the revolute line
frame's four through Log(L₀⁻¹·L), the prismatic direction's two through d's angle from d₀. Each θ_m
meets only its own frame's factor, so the normal equations' θ block is diagonal: the joint's and B's
10 or 12 unknowns are solved from its Schur complement, and the θ's follow, O(M) per iteration.

`SE3 Log`'s right Jacobian inverse is taken to third order, J_r⁻¹(e) ≈ I + ½ad(e) + ad(e)²/12: the
residuals of a fit are small, and the error of that series, O(‖e‖⁴), moves the optimum by less than the
solver's tolerance.
"""

from __future__ import annotations

import numpy as np

from estimator.geometry import se3_exp, se3_inv
from estimator.graph import JointParams, batch_log, motion
from estimator.types import REVOLUTE

_REVOLUTE_DIRECTIONS = [0, 1, 3, 4]  # L's tangent directions that move the axis (2, 5 are the gauge)


def _hat(w: np.ndarray) -> np.ndarray:
    """(…, 3) → (…, 3, 3) skew matrices."""
    out = np.zeros((*w.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return out


def adjoint(T: np.ndarray) -> np.ndarray:
    """Ad_T for (…, 4, 4) poses in (ω, v) coordinates: [[R, 0], [t^R, R]]."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros((*T.shape[:-2], 6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., 3:, :3] = _hat(t) @ R
    return out


def log_jacobian(e: np.ndarray) -> np.ndarray:
    """J_r⁻¹(e) of SE(3) Log at residuals e (M, 6), to third order."""
    ad = np.zeros((len(e), 6, 6))
    W, V = _hat(e[:, :3]), _hat(e[:, 3:])
    ad[:, :3, :3], ad[:, 3:, 3:], ad[:, 3:, :3] = W, W, V
    return np.eye(6) + 0.5 * ad + ad @ ad / 12.0


def _unit3_basis(d: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the tangent plane of the unit vector d."""
    a = np.eye(3)[int(np.argmin(np.abs(d)))]
    b1 = np.cross(d, a)
    b1 /= np.linalg.norm(b1)
    return np.stack([b1, np.cross(d, b1)], 1)


class _Problem:
    def __init__(self, kind, Z, Lam, theta0, anchor, theta_sigma, huber_k, J0=None, twist_sigma=None):
        self.kind, self.Lam, self.theta0 = kind, np.asarray(Lam, float), np.asarray(theta0, float)
        self.Zinv = se3_inv(np.asarray(Z, float))
        self.free = np.ones(len(Z), bool)
        self.free[anchor] = False
        self.prior = 0.0 if not theta_sigma else 1.0 / theta_sigma**2
        self.k = huber_k
        self.nj = 4 if kind == REVOLUTE else 2
        self.ng = self.nj + 6
        self.J0 = None if J0 is None or not twist_sigma else np.array(J0, float)
        self.twist_info = 0.0 if self.J0 is None else 1.0 / twist_sigma**2
        if self.J0 is not None and kind == REVOLUTE:
            self.J0_inv = se3_inv(self.J0)
        elif self.J0 is not None:
            self.J0 = self.J0 / np.linalg.norm(self.J0)
            self.J0_basis = _unit3_basis(self.J0)

    def params(self, J, B, th) -> JointParams:
        L, d = (J, None) if self.kind == REVOLUTE else (None, J)
        return JointParams(self.kind, L, d, B, np.arange(len(th)), th)

    def residuals(self, J, B, th):
        p = self.params(J, B, th)
        return batch_log(self.Zinv @ motion(self.kind, p.axis, p.point, th) @ B)

    def weights(self, e):
        """Huber IRLS weights of the frames, and the robust cost Σ ρ(r_m) + the θ prior."""
        r2 = np.einsum("mi,mij,mj->m", e, self.Lam, e)
        r = np.sqrt(np.maximum(r2, 0.0))
        if self.k:
            w = np.where(r <= self.k, 1.0, self.k / np.maximum(r, 1e-300))
            rho = np.where(r <= self.k, 0.5 * r2, self.k * r - 0.5 * self.k**2)
        else:
            w, rho = np.ones_like(r), 0.5 * r2
        return w, float(rho.sum())

    def twist_residual(self, J) -> tuple[np.ndarray, np.ndarray]:
        """The twist prior's residual (nj,) and its Jacobian in J's tangent (nj, nj): the free part of
        Log(L₀⁻¹·L) (revolute), or d's angle from d₀ in d₀'s tangent basis (prismatic)."""
        if self.kind == REVOLUTE:
            e = batch_log((self.J0_inv @ J)[None])[0]
            return e[_REVOLUTE_DIRECTIONS], log_jacobian(e[None])[0][np.ix_(_REVOLUTE_DIRECTIONS, _REVOLUTE_DIRECTIONS)]
        c = float(np.clip(self.J0 @ J, -1.0, 1.0))
        v = J - c * self.J0
        s = float(np.linalg.norm(v))
        scale = np.arctan2(s, c) / s if s > 1e-12 else 1.0
        return scale * (self.J0_basis.T @ v), self.J0_basis.T @ _unit3_basis(J)

    def cost(self, J, B, th) -> tuple[float, np.ndarray]:
        """The objective at (J, B, θ), and the residuals it was computed from."""
        e = self.residuals(J, B, th)
        _, c = self.weights(e)
        c += 0.5 * self.prior * float(np.sum((th - self.theta0)[self.free] ** 2))
        if self.J0 is not None:
            c += 0.5 * self.twist_info * float(np.sum(self.twist_residual(J)[0] ** 2))
        return c, e

    def jacobians(self, J, B, th, e):
        """(M, 6, ng) with respect to the joint's and B's tangents, and (M, 6) with respect to θ_m."""
        Jri = log_jacobian(e)
        M = len(th)
        if self.kind == REVOLUTE:
            A = adjoint(se3_inv(B) @ J)  # (6, 6)
            Rz_inv = np.tile(np.eye(4), (M, 1, 1))
            c, s = np.cos(th), np.sin(th)
            Rz_inv[:, 0, 0], Rz_inv[:, 0, 1], Rz_inv[:, 1, 0], Rz_inv[:, 1, 1] = c, s, -s, c
            HJ = Jri @ A @ (adjoint(Rz_inv) - np.eye(6))[:, :, _REVOLUTE_DIRECTIONS]
            Hth = Jri @ A[:, 2]
        else:
            AdBi = adjoint(se3_inv(B))[:, 3:]  # (6, 3)
            HJ = Jri @ (AdBi @ _unit3_basis(J))[None] * th[:, None, None]
            Hth = Jri @ (AdBi @ J)
        return np.concatenate([HJ, Jri], axis=2), Hth

    def normal_equations(self, J, B, th, e):
        """Gauss–Newton terms in blocks: the joint's and B's (A (ng, ng), their coupling to the free
        θ's C (ng, f), the θ block's diagonal D (f,)), and the gradient (b_g (ng,), b_θ (f,))."""
        w, _ = self.weights(e)
        Hg, Ht = self.jacobians(J, B, th, e)
        WL = self.Lam * w[:, None, None]
        f = self.free
        LHg, LHt = WL @ Hg, np.einsum("mij,mj->mi", WL, Ht)
        A = np.einsum("mia,mib->ab", Hg, LHg)
        C = np.einsum("mia,mi->am", Hg, LHt)[:, f]
        D = np.einsum("mi,mi->m", Ht, LHt)[f] + self.prior
        bg = np.einsum("mia,mi->a", LHg, e)
        bt = np.einsum("mi,mi->m", LHt, e)[f] + self.prior * (th - self.theta0)[f]
        if self.J0 is not None:
            r, Jp = self.twist_residual(J)
            nj = self.nj
            A[:nj, :nj] += self.twist_info * Jp.T @ Jp
            bg[:nj] += self.twist_info * Jp.T @ r
        return A, C, D, bg, bt

    def retract(self, J, B, th, dx):
        ng = self.ng
        if self.kind == REVOLUTE:
            xi = np.zeros(6)
            xi[_REVOLUTE_DIRECTIONS] = dx[:4]
            J2 = J @ se3_exp(xi)
        else:
            J2 = J + _unit3_basis(J) @ dx[:2]
            J2 = J2 / np.linalg.norm(J2)
        th2 = th.copy()
        th2[self.free] += dx[ng:]
        return J2, B @ se3_exp(dx[ng - 6 : ng]), th2


def solve(kind: str, Z: np.ndarray, Lam: np.ndarray, theta0: np.ndarray, J0: np.ndarray, B0: np.ndarray,
          anchor: int = 0, theta_sigma: float | None = None, huber_k: float | None = None,
          max_iterations: int = 50, rel_tol: float = 1e-8, twist_sigma: float | None = None) -> JointParams:
    """The batch optimum of one joint type from (J0, B0, θ0): L (revolute line frame) or d (prismatic
    direction), B, θ per frame (frames 0…M−1, θ[anchor] = 0), and the marginal covariance of the
    joint's direction (2×2) in `dir_cov`. twist_sigma: a prior on the joint's free directions about J0."""
    pb = _Problem(kind, Z, Lam, theta0, anchor, theta_sigma, huber_k, J0, twist_sigma)
    J = np.array(J0, float) if kind == REVOLUTE else np.asarray(J0, float) / np.linalg.norm(J0)
    B, th = np.array(B0, float), np.array(theta0, float)
    th[anchor] = 0.0
    (cost, e), lam = pb.cost(J, B, th), 1e-5
    for _ in range(max_iterations):
        A, C, D, bg, bt = pb.normal_equations(J, B, th, e)
        improved = False
        while lam < 1e10:
            try:
                dx = _damped_step(A, C, D, bg, bt, lam)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            cand = pb.retract(J, B, th, dx)
            new, e_new = pb.cost(*cand)
            if new < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        (J, B, th), e = cand, e_new
        done = cost - new <= rel_tol * cost
        cost, lam = new, max(lam / 10.0, 1e-12)
        if done:
            break
    p = pb.params(J, B, th)
    A, C, D, _, _ = pb.normal_equations(J, B, th, e)
    try:  # the marginal covariance of the joint and B: the inverse of the θ's Schur complement
        p.dir_cov = np.linalg.inv(A - (C / np.maximum(D, 1e-300)) @ C.T)[:2, :2]  # unobserved θ: C = 0
    except np.linalg.LinAlgError:
        pass
    p.has_cov = True
    return p


def _damped_step(A, C, D, bg, bt, lam):
    """The Levenberg–Marquardt step of the blocked normal equations, damping λ·diag(H): the joint's and
    B's part from the Schur complement of the diagonal θ block, then the θ's."""
    Ad = A + lam * np.diag(np.diag(A) + 1e-12)
    Dd = D + lam * (D + 1e-12)
    CD = C / Dd
    dg = np.linalg.solve(Ad - CD @ C.T, -bg + CD @ bt)
    return np.concatenate([dg, -(bt + C.T @ dg) / Dd])
