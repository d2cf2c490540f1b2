"""The articulation-regularised part-pose graph (paper eq. 4) in GTSAM, solved with iSAM2 per chunk.

One module, over the usual 400 lines, because it is one model: the factors' analytic Jacobians, the
vectorised closed form the back-end scores residuals with, and the solver all encode the same
parameterisation, and a change to one is a change to all.

Paper eq. 4 asks for one shared twist ξ and a θ_m per frame such that exp(ξθ_m) moves the part's points
from the anchor frame A to frame m. Two design choices make that well-posed and cheap online:

* **Gauge by construction.** ξθ has a free scale and sign, and an unconstrained 6-D ξ slides to ξ ≈ 0.
  Each joint type gets its own minimal parameterisation instead:
  revolute — a line frame L ∈ SE(3) whose z-axis is the joint axis, exp(ξθ) = L·Rz(θ)·L⁻¹ (‖ω‖ = 1
  holds exactly); prismatic — a direction d ∈ S² (Unit3), exp(ξθ) = Trans(θ d) (ω = 0, ‖v‖ = 1). L has
  two directions that move nothing (spin about and slide along its own z-axis); a tight prior pins
  exactly those. A base pose B (the part at θ = 0) absorbs the noise of the anchor's own points, and a
  tight prior θ_anchor = 0 fixes the remaining θ offset. The twist prior (`twist_sigma`) on the other
  directions of L / d regularises early, short motions.
* **Points summarised per frame.** The robust point factors of one frame, ‖p_j^m − A_T_m·P_j‖ with
  Huber weights, are a rigid least-squares problem in A_T_m alone; their exact quadratic around the
  (IRLS-Kabsch) optimum Z_m is one 6-D pose factor with information Λ_m = Σ_j w_j G_jᵀG_j / σ². So a
  frame adds one factor on (J, B, θ_m) instead of |P_m| point factors, and iSAM2's per-update work stays
  flat: a new chunk eliminates its new θ's into the 12-D root {J, B}; old factors are relinearised
  only when J or B moves past `relinearize_threshold` from their linearisation point, which stops
  happening once the joint has converged.

Factor errors are e_m = Log(Z_m⁻¹·T_m) with T_m = S(θ_m)·B (right-perturbation coordinates, (ω, v)),
with analytic Jacobians.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from estimator.geometry import se3_inv
from estimator.types import PRISMATIC, REVOLUTE

log = logging.getLogger(__name__)

_Z_TWIST = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # rotation about L's own z-axis
_GAUGE_SIGMA = 1e-4  # prior on the null directions of L and on θ_anchor
_I6 = np.eye(6)
CHUNK = 8  # frames per θ vector variable
LIVE_CHUNKS = 16  # θ chunks iSAM2 keeps; older ones are marginalised into a linear factor on {J, B}


def _gtsam():
    try:
        import gtsam
    except ImportError as e:  # pragma: no cover - gtsam is a core dependency
        raise ImportError("estimator.graph needs gtsam (pip install 'gtsam>=4.3')") from e
    return gtsam


def _keys():
    g = _gtsam()
    return g.symbol("j", 0), g.symbol("b", 0), lambda m: g.symbol("t", int(m))


# ----------------------------------------------------------------------------------------------------
# Factors
# ----------------------------------------------------------------------------------------------------


def _revolute_factor(Z_inv, noise, kL, kB, kT, i, dim):
    """e = Log(Z⁻¹ · L·Rz(θ)·L⁻¹ · B), θ = component i of the chunk vector kT (of size dim); Jacobians
    from Ad algebra (see module docstring)."""
    g = _gtsam()

    def error(this, values, H):
        L = values.atPose3(kL)
        B = values.atPose3(kB)
        th = float(values.atVector(kT)[i])
        Rz = g.Pose3(g.Rot3.Rz(th), np.zeros(3))
        S = L.compose(Rz).compose(L.inverse())
        E = Z_inv.compose(S).compose(B)
        Hlog = np.zeros((6, 6), order="F")
        e = g.Pose3.Logmap(E, Hlog)
        if H is not None:
            # S(L·exp δ) = S·exp(Ad_L (Ad_{Rz⁻¹} − I) δ); S(θ+ε) = S·exp(ε Ad_L ẑ); then move past B.
            A = B.inverse().compose(L).AdjointMap()
            H[0] = Hlog @ A @ (Rz.inverse().AdjointMap() - _I6)
            H[1] = Hlog
            Ht = np.zeros((6, dim))
            Ht[:, i] = Hlog @ (A @ _Z_TWIST)
            H[2] = Ht
        return e

    return g.CustomFactor(noise, [kL, kB, kT], error)


def _prismatic_factor(Z_inv, noise, kD, kB, kT, i, dim):
    """e = Log(Z⁻¹ · Trans(θ d) · B), θ = component i of the chunk vector kT."""
    g = _gtsam()

    def error(this, values, H):
        d = values.atUnit3(kD)
        B = values.atPose3(kB)
        th = float(values.atVector(kT)[i])
        dv = d.point3()
        E = Z_inv.compose(g.Pose3(g.Rot3(), th * dv)).compose(B)
        Hlog = np.zeros((6, 6), order="F")
        e = g.Pose3.Logmap(E, Hlog)
        if H is not None:
            AdBi = B.inverse().AdjointMap()
            H[0] = Hlog @ AdBi[:, 3:] @ (th * d.basis())
            H[1] = Hlog
            Ht = np.zeros((6, dim))
            Ht[:, i] = Hlog @ (AdBi[:, 3:] @ dv)
            H[2] = Ht
        return e

    return g.CustomFactor(noise, [kD, kB, kT], error)


# ----------------------------------------------------------------------------------------------------
# Closed-form model poses (vectorised), for residuals and initial values
# ----------------------------------------------------------------------------------------------------


@dataclass
class JointParams:
    """A fitted joint in the graph's frame: type, line frame L (revolute) or direction d (prismatic),
    base pose B, θ per added frame, and the marginal covariance of J's tangent (2×2 direction block)."""

    kind: str
    L: np.ndarray | None  # (4,4) revolute line frame: axis = L[:3,2], point = L[:3,3]
    d: np.ndarray | None  # (3,) prismatic unit direction
    B: np.ndarray  # (4,4)
    frames: np.ndarray  # (M,) the frame ids that carry a θ
    thetas: np.ndarray  # (M,)
    dir_cov: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    has_cov: bool = False

    @property
    def axis(self) -> np.ndarray:
        return self.L[:3, 2].copy() if self.kind == REVOLUTE else self.d.copy()

    @property
    def point(self) -> np.ndarray:
        return self.L[:3, 3].copy() if self.kind == REVOLUTE else self.B[:3, 3].copy()


def motion(kind: str, axis: np.ndarray, point: np.ndarray, thetas: np.ndarray) -> np.ndarray:
    """S(θ) = exp(ξθ) for each θ: (M,4,4). Revolute about the line (point, axis); prismatic along axis."""
    thetas = np.asarray(thetas, dtype=float)
    M = len(thetas)
    S = np.tile(np.eye(4), (M, 1, 1))
    a = np.asarray(axis, dtype=float)
    if kind == REVOLUTE:
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        s, c = np.sin(thetas)[:, None, None], np.cos(thetas)[:, None, None]
        R = np.eye(3) + s * K + (1 - c) * (K @ K)
        S[:, :3, :3] = R
        S[:, :3, 3] = np.asarray(point) - R @ np.asarray(point)
    else:
        S[:, :3, 3] = thetas[:, None] * a
    return S


def batch_log(T: np.ndarray) -> np.ndarray:
    """Vectorised SE(3) log for (M,4,4) transforms with rotations below π − 1e-3 (residuals)."""
    R, t = T[:, :3, :3], T[:, :3, 3]
    cos_t = np.clip(0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0), -1.0, 1.0)
    th = np.arccos(cos_t)
    small = th < 1e-4
    safe_th = np.where(small, 1.0, th)
    f = np.where(small, 1.0 + th**2 / 6.0, th / np.sin(safe_th))
    sk = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    w = 0.5 * f[:, None] * sk
    half = 0.5 * safe_th
    D = np.where(small, 1.0 / 12.0, (1.0 - half * np.cos(half) / np.sin(half)) / safe_th**2)
    Wt = _cross(w, t)
    WWt = _cross(w, Wt)
    v = t - 0.5 * Wt + D[:, None] * WWt
    return np.concatenate([w, v], 1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a × b of (M, 3) arrays (np.cross costs more than the rest of batch_log together)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], 1)


def residuals(params: JointParams, Z: np.ndarray, Z_inv: np.ndarray | None = None) -> np.ndarray:
    """e_m = Log(Z_m⁻¹ · S(θ_m) · B) for the frames of `params`: (M, 6)."""
    S = motion(params.kind, params.axis, params.point, params.thetas)
    T = S @ params.B
    Zi = se3_inv(Z) if Z_inv is None else Z_inv
    return batch_log(Zi @ T)


def chi2(params: JointParams, Z: np.ndarray, Lam: np.ndarray) -> float:
    e = residuals(params, Z)
    return float(np.einsum("mi,mij,mj->", e, Lam, e))


# ----------------------------------------------------------------------------------------------------
# The graph
# ----------------------------------------------------------------------------------------------------


@dataclass
class GraphNoise:
    """Noise of the graph's priors; pose factors carry their own information."""

    twist_sigma: float = 0.1  # rad / m: prior on L's or d's non-gauge directions (None → no prior)
    theta_sigma: float | None = np.deg2rad(25.0)  # prior on each θ_m about its initial value
    huber_k: float | None = None  # robust kernel on the pose factors (whitened units); None → Gaussian


class _Grow:
    """An append-only stack of fixed-shape arrays with amortised O(1) extends and a free view."""

    def __init__(self, shape):
        self._a = np.zeros((16, *shape))
        self._n = 0

    def extend(self, X) -> None:
        """Append the arrays of the stack X (K, *shape)."""
        n = self._n + len(X)
        if n > len(self._a):
            grown = np.zeros((max(n, 2 * len(self._a)), *self._a.shape[1:]))
            grown[: self._n] = self._a[: self._n]
            self._a = grown
        self._a[self._n : n] = X
        self._n = n

    def view(self) -> np.ndarray:
        return self._a[: self._n]


class JointGraph:
    """One joint type's articulation-regularised graph, solved incrementally (iSAM2) or in batch (LM).

    add(frames, Z, Lam, theta0) stages one chunk of per-frame pose summaries; update() runs one iSAM2
    step on what was staged; solve_batch() re-solves everything with GTSAM's Levenberg–Marquardt (the
    benchmark's batch baseline; the back-end's batch solves use estimator.batch_lm on the same cost).
    """

    def __init__(
        self,
        kind: str,
        J0: np.ndarray,
        B0: np.ndarray,
        anchor_frame: int,
        noise: GraphNoise | None = None,
        relinearize_threshold: float = 0.02,
        relinearize_skip: int = 4,
        live_chunks: int | None = LIVE_CHUNKS,
    ):
        if kind not in (REVOLUTE, PRISMATIC):
            raise ValueError(f"unknown joint type {kind!r}")
        g = _gtsam()
        self.kind = kind
        self.noise = noise or GraphNoise()
        self.anchor_frame = int(anchor_frame)
        self.kJ, self.kB, self.kT = _keys()
        self.frames: list[int] = []
        self._Z = _Grow((4, 4))
        self._Lam = _Grow((6, 6))
        self._Zinv = _Grow((4, 4))
        self._slot: dict[int, tuple[int, int]] = {}  # frame → (θ chunk key, component)
        self._chunks: list[int] = []
        self.live_chunks = live_chunks
        self._n_marg = 0  # the oldest chunks, marginalised out of iSAM2
        self._marg_thetas: list[np.ndarray] = []
        self._marg_values = g.Values()  # their values at marginalisation, for batch re-solves
        self._graph = g.NonlinearFactorGraph()  # everything, for batch solves
        self._new_graph = g.NonlinearFactorGraph()
        self._new_values = g.Values()
        self._values = g.Values()  # current best estimate (batch) or the iSAM2 estimate
        J = self._J_value(J0)
        B = g.Pose3(np.asarray(B0, dtype=float))
        for k, v in ((self.kJ, J), (self.kB, B)):
            self._new_values.insert(k, v)
            self._values.insert(k, v)
        for f in self._priors(J, B):
            self._graph.add(f)
            self._new_graph.add(f)
        params = g.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        params.relinearizeSkip = relinearize_skip
        self._isam = g.ISAM2(params)
        self._isam_dirty = True
        self.relinearized = 0  # variables relinearised over all updates (a diagnostic)
        self._cache: JointParams | None = None

    # -- construction ------------------------------------------------------------------------------
    def _J_value(self, J0):
        g = _gtsam()
        if self.kind == REVOLUTE:
            return g.Pose3(np.asarray(J0, dtype=float))
        d = np.asarray(J0, dtype=float)
        return g.Unit3(d / np.linalg.norm(d))

    def _priors(self, J, B):
        g = _gtsam()
        out = []
        ts = self.noise.twist_sigma
        if self.kind == REVOLUTE:
            big = ts if ts else 1e6
            sig = np.array([big, big, _GAUGE_SIGMA, big, big, _GAUGE_SIGMA])
            out.append(g.PriorFactorPose3(self.kJ, J, g.noiseModel.Diagonal.Sigmas(sig)))
        elif ts:
            out.append(g.PriorFactorUnit3(self.kJ, J, g.noiseModel.Isotropic.Sigma(2, ts)))
        # B is fixed by the anchor frame's own factor; a very weak prior only keeps it defined when
        # a caller builds a graph before adding frames.
        out.append(g.PriorFactorPose3(self.kB, B, g.noiseModel.Isotropic.Sigma(6, 10.0)))
        return out

    def add(self, frames, Z, Lam, theta0) -> None:
        """Stage frames: ids (K,), pose summaries Z (K,4,4) in the graph frame, information Lam (K,6,6)
        in Log(Z⁻¹T) coordinates, initial θ (K,).

        The θ's of up to CHUNK consecutive frames share one vector variable: the graph is a star
        around the root {J, B}, and iSAM2 re-attaches every child of the root on each update, so
        grouping the children keeps that work an eighth of one-variable-per-frame.
        """
        g = _gtsam()
        noise = self.noise
        frames = [int(m) for m in frames]
        for m in frames:
            if m in self._slot:
                raise ValueError(f"frame {m} already in the graph")
        make = _revolute_factor if self.kind == REVOLUTE else _prismatic_factor
        Z = np.asarray(Z, dtype=float)[: len(frames)]
        Lam = np.asarray(Lam, dtype=float)[: len(frames)]
        Zinv = se3_inv(Z)
        info = 0.5 * (Lam + np.swapaxes(Lam, 1, 2))
        self._Z.extend(Z)
        self._Zinv.extend(Zinv)
        self._Lam.extend(Lam)
        self.frames.extend(frames)
        for c0 in range(0, len(frames), CHUNK):
            idx = list(range(c0, min(c0 + CHUNK, len(frames))))
            dim = len(idx)
            kt = self.kT(len(self._chunks))
            self._chunks.append(kt)
            th = np.array([0.0 if frames[k] == self.anchor_frame else float(theta0[k]) for k in idx])
            free = noise.theta_sigma if noise.theta_sigma else 1e6  # None: no prior but the gauge
            sig = np.array([_GAUGE_SIGMA if frames[k] == self.anchor_frame else free for k in idx])
            fs = [g.PriorFactorVector(kt, th, g.noiseModel.Diagonal.Sigmas(sig))]
            for i, k in enumerate(idx):
                self._slot[frames[k]] = (kt, i)
                nm = g.noiseModel.Gaussian.Information(info[k])
                if noise.huber_k:
                    nm = g.noiseModel.Robust.Create(g.noiseModel.mEstimator.Huber.Create(noise.huber_k), nm)
                fs.append(make(g.Pose3(Zinv[k]), nm, self.kJ, self.kB, kt, i, dim))
            for f in fs:
                self._graph.add(f)
                self._new_graph.add(f)
            self._new_values.insert(kt, th)
            self._values.insert(kt, th)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def Z(self) -> np.ndarray:
        return self._Z.view()

    @property
    def Zinv(self) -> np.ndarray:
        return self._Zinv.view()

    @property
    def Lam(self) -> np.ndarray:
        return self._Lam.view()

    # -- solving -----------------------------------------------------------------------------------
    def update(self, extra_iterations: int = 0, hold: bool = False) -> None:
        """One iSAM2 step with the staged chunk (plus optional extra relinearisation passes).

        hold: keep J and B at their linearisation point this time (noRelinKeys) — for a model that
        is losing the type selection by far, whose relinearisations would touch every factor for
        nothing; its chunks are still added and solved on the cached linearisation.
        """
        g = _gtsam()
        if hold:
            keys = g.KeyList()
            keys.push_back(self.kJ)
            keys.push_back(self.kB)
            r = self._isam.update(self._new_graph, self._new_values, [], None, keys)
        else:
            r = self._isam.update(self._new_graph, self._new_values)
        self.relinearized += r.getVariablesRelinearized()
        for _ in range(extra_iterations):
            self._isam.update()
        self._new_graph = g.NonlinearFactorGraph()
        self._new_values = g.Values()
        self._values = self._isam.calculateEstimate()
        self._cache = None
        self._isam_dirty = False
        self._marginalise_old()

    def _marginalise_old(self) -> None:
        """Keep iSAM2's work per update flat on long interactions: every chunk is a leaf hanging off
        the root {J, B}, and iSAM2 re-attaches all of them on each update, so chunks beyond the
        newest `live_chunks` are marginalised into a linear factor on {J, B}. That also fixes J's and
        B's linearisation point — by then (≥ live_chunks·CHUNK frames) the joint has converged; the
        final refinement relinearises everything anyway. Their θ's keep the value they had."""
        if not self.live_chunks:
            return
        live = len(self._chunks) - self._n_marg
        if live <= self.live_chunks:
            return
        g = _gtsam()
        old = self._chunks[self._n_marg : len(self._chunks) - self.live_chunks]
        keys = g.KeyList()
        for k in old:
            keys.push_back(k)
        try:
            self._isam.marginalizeLeaves(keys)
        except RuntimeError as e:  # not leaves after all: stop marginalising, stay exact
            log.warning("iSAM2 marginalisation failed (%s); keeping all θ chunks", e)
            self.live_chunks = None
            return
        for k in old:
            v = self._values.atVector(k)
            self._marg_thetas.append(v)
            self._marg_values.insert(k, v)
        self._n_marg += len(old)
        self._values = self._isam.calculateEstimate()

    def start(self, max_iterations: int = 50, seed: JointParams | None = None) -> None:
        """Hand what is staged to iSAM2 as its first update, at its batch solution: `seed` (a solve of
        the same graph, e.g. estimator.batch_lm's), else GTSAM's LM from the initial values."""
        g = _gtsam()
        if seed is None:
            self.solve_batch(max_iterations)
        else:
            self._seed(seed)
        self._isam.update(self._new_graph, self._subset(self._new_values.keys()))
        self._new_graph = g.NonlinearFactorGraph()
        self._new_values = g.Values()
        self._values = self._isam.calculateEstimate()
        self._cache = None
        self._isam_dirty = False

    def _seed(self, p: JointParams) -> None:
        """Set the current values from a solution with a θ for every staged frame."""
        g = _gtsam()
        v = g.Values()
        v.insert(self.kJ, g.Pose3(p.L) if self.kind == REVOLUTE else g.Unit3(p.d / np.linalg.norm(p.d)))
        v.insert(self.kB, g.Pose3(p.B))
        th = dict(zip(np.asarray(p.frames).tolist(), np.asarray(p.thetas, dtype=float), strict=True))
        vec: dict[int, np.ndarray] = {}
        for m in self.frames:
            kt, i = self._slot[m]
            vec.setdefault(kt, self._values.atVector(kt).copy())[i] = th[m]
        for kt, x in vec.items():
            v.insert(kt, x)
        self._values = v
        self._cache = None

    def _subset(self, keys):
        """The current values of `keys` (to seed iSAM2 with the batch solution)."""
        g = _gtsam()
        out = g.Values()
        v = self._values
        for k in keys:
            if k == self.kJ:
                out.insert(k, v.atPose3(k) if self.kind == REVOLUTE else v.atUnit3(k))
            elif k == self.kB:
                out.insert(k, v.atPose3(k))
            else:
                out.insert(k, v.atVector(k))
        return out

    def solve_batch(self, max_iterations: int = 50, rel_tol: float = 1e-8) -> None:
        """Levenberg–Marquardt over the whole graph from the current values (does not touch iSAM2)."""
        g = _gtsam()
        p = g.LevenbergMarquardtParams()
        p.setMaxIterations(max_iterations)
        p.setRelativeErrorTol(rel_tol)
        p.setAbsoluteErrorTol(1e-12)
        init = g.Values(self._values)
        for k in self._chunks[: self._n_marg]:
            if not init.exists(k):
                init.insert(k, self._marg_values.atVector(k))
        self._values = g.LevenbergMarquardtOptimizer(self._graph, init, p).optimize()
        self._cache = None

    def params(self, with_covariance: bool = False, batch: bool = False) -> JointParams:
        """The current estimate (cached until the graph changes); with_covariance adds J's marginal
        direction covariance (iSAM2's, or from a batch Marginals when `batch` or not yet in iSAM2)."""
        c = self._cache
        if c is not None and len(c.frames) == len(self.frames) and (not with_covariance or c.has_cov):
            return c
        g = _gtsam()
        v = self._values
        B = v.atPose3(self.kB).matrix()
        # Frames were added chunk by chunk, in order: the θ's are the chunks concatenated.
        live = [v.atVector(k) for k in self._chunks[self._n_marg :] if v.exists(k)]
        parts = ([] if batch else self._marg_thetas[:]) + live
        if batch:
            parts = [v.atVector(k) for k in self._chunks]
        thetas = np.concatenate(parts) if parts else np.zeros(0)
        if self.kind == REVOLUTE:
            jp = JointParams(REVOLUTE, v.atPose3(self.kJ).matrix(), None, B, np.array(self.frames), thetas)
        else:
            jp = JointParams(PRISMATIC, None, v.atUnit3(self.kJ).point3(), B, np.array(self.frames), thetas)
        if with_covariance:
            try:
                if batch or self._isam_dirty:
                    C = g.Marginals(self._graph, v).marginalCovariance(self.kJ)
                else:
                    C = self._isam.marginalCovariance(self.kJ)
                jp.dir_cov = np.asarray(C)[:2, :2] if self.kind == REVOLUTE else np.asarray(C)
            except RuntimeError:  # indeterminant system: leave NaN
                pass
        jp.has_cov = with_covariance
        self._cache = jp
        return jp

    def error(self) -> float:
        """The graph's total nonlinear error at the current values (½ Σ whitened², priors included)."""
        return float(self._graph.error(self._values))
