"""The hand as a cue to the part's motion, where the part's own tracks give none, or not the part's.

While the hand grasps, its grasp point moves with the part: along a line for a prismatic joint, on a
circle about the hinge for a revolute one. Real depth sensors return nothing on black, glossy and glass
fronts, so the part's own tracks may have no 3-D point at all, while the hand (skin) returns depth
well. The hand's trajectory — per frame the median 3-D point of its mask's tip — then still gives
the joint. The hand also reaches and leaves: a grasp begins when the hand comes to rest on the handle, so
the part's motion is looked for between the hand's first rest that follows a motion and its next rest
(the release), as the stretch of the trajectory from the grasp that one line or one circle explains
(RANSAC), and the joint is fitted to that stretch alone. The same grasp point checks the tracks: a
joint that barely moves it while the hand carries it along is not the part's (`hand_joint_if_lost`), and
where the tracks miss part of the motion, the hand carries θ over it (`carried_by_hand`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from estimator.exclusion import dominant_plane
from estimator.hands.base import hand_tip
from estimator.lifting import backproject, project, transform
from estimator.types import PRISMATIC, REVOLUTE, JointEstimate

TOL = 0.015  # m: the hand's trajectory within this of one line or circle is one grasp's motion
MIN_TRAVEL = 0.05  # m: less is a hand resting on the part, not operating it
MIN_PIXELS = 30  # fewer hand pixels with valid depth give no point
RANSAC_ITERATIONS = 300
MAX_GAP = 3  # frames of a stretch that the model may miss in a row (a noisy frame, a frame without depth)
RADIUS_RANGE = (0.15, 2.0)  # m: a handle sits near a door's or flap's far edge, within a cabinet's size
LINE_SPREAD = 0.1  # a prismatic grasp's spread across its line, relative to along it, at most
LINE_RATIO = 1.8  # a line's RMS residual over the circle's above which the grasp swings (revolute)
REST_FRAMES = 4  # frames the hand must be still to count as at rest (a grasp)
PLANE_RADII = (0.15, 0.3)  # m around the grasp point: the face the part rests flush with, nearest first
PLANE_TOL = 0.01  # m: depth within this of the plane is on it
PLANE_MIN_POINTS = 200  # valid depth pixels on the plane, at least
PLANE_SAMPLES = 2000  # depth pixels the plane is searched among
# A prismatic joint this close to the face's normal or plane is held to it. The hand's line keeps within
# about 12° of the part's motion; a face measured on a dark or glass front, through its handle bar and a
# patch of the front, can be 15-25° off, and then the hand's own line is the better axis.
PLANE_MAX_ANGLE = np.radians(13.0)
SLIDE_RATIO = 0.2  # a grasp that leaves its face by less than this share of its travel along it slides
# A grasp that a hinge in its face would turn off the face's normal by half its swing, but that turns
# off it by less than this share of that, is pulled straight out (a drawer's path bowed by the hand).
PULL_SHARE = 0.5
# The hand moved its grasp point this many times further than the tracks' joint moves it: the tracks are
# not on the part. Tracks that follow it stay well within this, counted over the frames they pose (they
# are often lost before the motion ends); docs/pipeline.md gives the measured ratios.
LOST_RATIO = 5.0
# m: a grasp point further than this from the tracks' joint's locus has let go of the part, or the axis is
# too far off to carry θ on by it: the tip slides on the handle by about TOL, and a joint 2° off departs a
# 0.5 m swing's circle by ~1.5 cm over a quarter turn.
CARRY_TOL = 2 * TOL


def hand_point(mask: np.ndarray, depth_mm: np.ndarray, K: np.ndarray, T_wc: np.ndarray,
               d_min: float, d_max: float) -> np.ndarray:
    """p_w (3,): the grasp point in the world — the median 3-D point of the hand's tip (`hand_tip`; NaN
    without enough valid depth)."""
    W = mask.shape[1]
    idx = hand_tip(mask)
    u, v = idx % W, idx // W
    z = depth_mm.reshape(-1)[idx].astype(float) * 1e-3
    ok = (z >= d_min) & (z <= d_max)
    if ok.sum() < MIN_PIXELS:
        return np.full(3, np.nan)
    p_c = np.median(backproject(np.stack([u[ok], v[ok]], axis=1).astype(float), z[ok], K), axis=0)
    return transform(T_wc, p_c[None])[0]


def rest_plane(depth_mm: np.ndarray, K: np.ndarray, T_wc: np.ndarray, p_w: np.ndarray, d_min: float,
               d_max: float, seed: int = 0) -> np.ndarray | None:
    """The face the part rests flush with, as (n_w, offset) (4,), n_w the unit normal towards the
    camera, n_w·p + offset = 0: the dominant plane of the valid depth within PLANE_RADII of the grasp
    point p_w, the nearer radius first. A dark or glass front returns no depth itself; the carcass and
    the fronts around it do. None when no plane holds PLANE_MIN_POINTS."""
    rng = np.random.default_rng(seed)
    for radius in PLANE_RADII:
        near = _depth_near(depth_mm, K, T_wc, p_w, radius, d_min, d_max)
        if near is None:  # the grasp point is out of this frame's view
            return None
        P = near[0]
        if len(P) > PLANE_SAMPLES:
            P = P[rng.choice(len(P), PLANE_SAMPLES, replace=False)]
        face = None
        if len(P) >= PLANE_MIN_POINTS:
            face = dominant_plane(P, seed, tol=PLANE_TOL, min_share=0.0, iterations=RANSAC_ITERATIONS)
        if face is None or face[2].sum() < PLANE_MIN_POINTS:
            continue
        n, d, _ = face
        if d < 0:  # towards the camera: the camera centre on the positive side
            n, d = -n, -d
        n_w = T_wc[:3, :3] @ n
        return np.append(n_w, d - n_w @ T_wc[:3, 3])
    return None


def _depth_near(depth_mm: np.ndarray, K: np.ndarray, T_wc: np.ndarray, p_w: np.ndarray, radius: float,
                d_min: float, d_max: float) -> tuple[np.ndarray, float] | None:
    """The valid depth within `radius` of p_w, as camera-frame points (every second pixel of the
    square the sphere projects to), and their share of that square's pixels; None when p_w is behind
    the camera or the square outside the image."""
    p_c = transform(np.linalg.inv(T_wc), p_w[None])
    if not np.all(np.isfinite(p_c)) or p_c[0, 2] <= d_min:
        return None
    (u0, v0), z0 = project(K, p_c)[0][0], p_c[0, 2]
    H, W = depth_mm.shape
    r_px = int(np.ceil(K[0, 0] * radius / z0))
    u_lo, u_hi = max(int(u0) - r_px, 0), min(int(u0) + r_px + 1, W)
    v_lo, v_hi = max(int(v0) - r_px, 0), min(int(v0) + r_px + 1, H)
    if u_lo >= u_hi or v_lo >= v_hi:
        return None
    vv, uu = np.mgrid[v_lo:v_hi:2, u_lo:u_hi:2]
    z = depth_mm[vv, uu].astype(float).ravel() * 1e-3
    ok = (z >= d_min) & (z <= d_max)
    P = backproject(np.stack([uu.ravel()[ok], vv.ravel()[ok]], axis=1).astype(float), z[ok], K)
    P = P[np.linalg.norm(P - p_c, axis=1) <= radius]
    return P, len(P) / vv.size


def grasp_face(hand_w: np.ndarray, frames: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]],
               d_min: float, d_max: float) -> np.ndarray | None:
    """The rest plane (`rest_plane`) where the part rests flush: at one end of the grasp (`_grasp`),
    before the hand takes hold (an opening) or after it lets go (a closing). Each end is seen in the
    frame on its side of the grasp where the hand is furthest from the grasp point (a hand left in
    view rests near the handle). The flush end is the one where more of the view around the grasp
    point lies within PLANE_RADII[-1] of it: closed, the part's front and the carcass around it
    surround the handle; open, the handle stands out in the air, the room far behind it. `frames`
    holds each frame's (depth_mm, K, T_wc); None without a grasp point or a plane at either end."""
    ok = np.flatnonzero(np.all(np.isfinite(hand_w), axis=1))
    if len(ok) < 5:
        return None
    grasp = _grasp(hand_w[ok], TOL)
    ends = []
    for row, side in ((ok[grasp.start], np.arange(ok[grasp.start] + 1)),
                      (ok[grasp.stop - 1], np.arange(ok[grasp.stop - 1], len(hand_w)))):
        away = np.linalg.norm(hand_w[side] - hand_w[row], axis=1)
        away = np.where(np.isfinite(away), away, np.inf)  # no hand point: the hand is out of view
        m = next((m for m in side[np.argsort(-away, kind="stable")] if frames[m][2] is not None), None)
        if m is None:
            continue
        depth_mm, K, T_wc = frames[m]
        plane = rest_plane(depth_mm, K, T_wc, hand_w[row], d_min, d_max)
        if plane is not None:  # then the grasp point is in view, and so is the wider square around it
            share = _depth_near(depth_mm, K, T_wc, hand_w[row], PLANE_RADII[-1], d_min, d_max)[1]
            ends.append((share, plane))
    return max(ends, key=lambda end: end[0])[1] if ends else None


def _grasp_row(hand_w: np.ndarray) -> int | None:
    """The row where the hand first comes to rest on the part (`_grasp`); None with under 5 hand points."""
    ok = np.flatnonzero(np.all(np.isfinite(hand_w), axis=1))
    return int(ok[_grasp(hand_w[ok], TOL).start]) if len(ok) >= 5 else None


def hand_joint_if_lost(joint: JointEstimate, hand_w: np.ndarray, rows: np.ndarray, min_swing: float,
                       plane: np.ndarray | None = None) -> JointEstimate | None:
    """The hand's joint (`joint_from_hand`) when the tracks' `joint` did not follow the part, else None.
    The grasp point moves with the part: over the `rows` where the tracks pose the part, a joint that
    moves it less than 1/LOST_RATIO of the hand's travel there is not the part's. A door swung fast
    leaves few tracks on it, and points on the carcass beside it, dragged by its edge, outvote them."""
    grasp = _grasp_row(hand_w)
    if grasp is None or len(rows) < 2:
        return None
    moved = _travel_at(joint, hand_w[grasp], rows)
    P = hand_w[rows][np.all(np.isfinite(hand_w[rows]), axis=1)]
    if np.linalg.norm(np.diff(P, axis=0), axis=1).sum() <= LOST_RATIO * moved:
        return None  # not even the hand's path is that long: skip the fit
    hand = joint_from_hand(hand_w, min_swing, plane=plane)
    return hand if hand is not None and _travel_at(hand, hand_w[grasp], rows) > LOST_RATIO * moved else None


def carried_by_hand(joint: JointEstimate, hand_w: np.ndarray, rows: np.ndarray | None,
                    tol: float = CARRY_TOL) -> JointEstimate:
    """The tracks' `joint` with θ carried by the hand over the frames of the grasp that `rows` (where the
    tracks pose the part) leave out: after the last, and before the first. Tracks are often lost before
    the motion ends, or found only once it is under way, and θ is then held at their last or first
    posed value, short of how far the part moved. While the hand grasps, its point stays on the joint's
    locus through where it was at that posed frame (a circle about the hinge, a line along the pull),
    and its coordinate along that locus is the part's motion; the hand has let go (or not yet taken
    hold), or the axis is too far off to follow it, once more than MAX_GAP of its points in a row lie
    more than `tol` off the locus. Frames without a hand point between carried ones are interpolated,
    those beyond are held. Opening stays positive: the sign is chosen so that the furthest θ from the
    segment's first frame lies above it (tracks found mid-motion anchor θ = 0 there, so the largest |θ|
    may now lie before it)."""
    thetas = np.array(joint.thetas, dtype=float)
    earlier, later = _carry(joint, hand_w, rows, tol)
    if not later and not earlier:
        return joint
    first, last = int(np.min(rows)), int(np.max(rows))
    # earlier runs away from the first posed row, backwards in time
    known = earlier[::-1] + [(r, thetas[r]) for r in range(first, last + 1)] + later
    thetas = np.interp(np.arange(len(thetas)), *zip(*known, strict=True))
    out = dataclasses.replace(joint, thetas=thetas)
    moved = thetas - thetas[0]
    if moved[np.argmax(np.abs(moved))] < 0:
        out.axis, out.twist, out.thetas = -joint.axis, -joint.twist, -thetas
    return out


def followed_by_hand(joints: dict[str, JointEstimate], hand_w: np.ndarray) -> str | None:
    """The type of the joint among `joints` (one per type, each with the rows it posed) whose locus the
    grasp point keeps to for more than MAX_GAP frames longer past those rows (`carried_by_hand`); None
    when neither does. Over a small swing both models explain the tracks, and where the tracks are lost
    early the hand, still holding the part, shows which one it moves on: a drawer's pull leaves a wide
    circle, a door's swing leaves the line."""
    kept = {}
    for kind, joint in joints.items():
        earlier, later = _carry(joint, hand_w, joint.posed, CARRY_TOL)
        kept[kind] = len(earlier) + len(later)
    best = max(kept, key=kept.get, default=None)
    if best is None or any(kept[best] - n <= MAX_GAP for k, n in kept.items() if k != best):
        return None
    return best


def _carry(joint: JointEstimate, hand_w: np.ndarray, rows: np.ndarray | None,
           tol: float) -> tuple[list[tuple[int, float]], list[tuple[int, float]]]:
    """The (row, θ) that the hand carries before the first and after the last of `rows`, within the
    grasp (see `carried_by_hand`)."""
    ok = np.flatnonzero(np.all(np.isfinite(hand_w), axis=1))
    if rows is None or len(rows) == 0 or len(ok) < 5:
        return [], []
    thetas = np.array(joint.thetas, dtype=float)
    grasp = _grasp(hand_w[ok], TOL)
    first, last = int(np.min(rows)), int(np.max(rows))
    later = _carried(joint, hand_w, ok, thetas, last, ok[(ok > last) & (ok <= ok[grasp.stop - 1])], tol)
    earlier = _carried(joint, hand_w, ok, thetas, first, ok[(ok < first) & (ok >= ok[grasp.start])][::-1], tol)
    return earlier, later


def _carried(joint: JointEstimate, hand_w: np.ndarray, ok: np.ndarray, thetas: np.ndarray, posed: int,
             beyond: np.ndarray, tol: float) -> list[tuple[int, float]]:
    """(row, θ) of the hand points in the rows `beyond` the posed row `posed` (in the order they are
    carried, away from it) that stay on the joint's locus through the hand point at `posed` (or the
    nearest on its side); `ok`: the rows with a hand point. See `carried_by_hand`."""
    if not len(beyond):
        return []
    inside = ok[ok <= posed][::-1] if beyond[0] > posed else ok[ok >= posed]  # posed's side, nearest first
    if not len(inside) or abs(inside[0] - posed) > MAX_GAP:
        return []  # no hand point where the tracks posed the part: nothing to carry from
    ref = int(inside[0])
    out, misses = [], 0
    for r in beyond:
        dtheta, off = _along_locus(joint, hand_w[ref], hand_w[r])
        if off > tol:
            misses += 1
            if misses > MAX_GAP:
                break
            continue
        misses = 0
        out.append((int(r), float(thetas[ref] + dtheta)))
    return out


def _along_locus(joint: JointEstimate, p0: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """(Δθ, distance off the locus) of the point p against p0 moved by the joint: the angle about the
    hinge and the distance from p0's circle about it, or the distance along the axis and from its line."""
    a = joint.axis
    if joint.type == PRISMATIC:
        dp = p - p0
        dtheta = float(dp @ a)
        return dtheta, float(np.linalg.norm(dp - dtheta * a))
    q0, q = p0 - joint.origin, p - joint.origin
    q0p, qp = q0 - (q0 @ a) * a, q - (q @ a) * a
    dtheta = float(np.arctan2(a @ np.cross(q0p, qp), q0p @ qp))
    return dtheta, float(np.hypot(np.linalg.norm(qp) - np.linalg.norm(q0p), (q - q0) @ a))


def _travel_at(joint: JointEstimate, p_w: np.ndarray, rows: np.ndarray) -> float:
    """How far `joint` moves the point p_w over `rows`: its θ span, times p_w's distance from a hinge."""
    span = float(np.ptp(joint.thetas[rows]))
    if joint.type == PRISMATIC:
        return span
    q = p_w - joint.origin
    return span * float(np.linalg.norm(q - (q @ joint.axis) * joint.axis))


def _held_to_face(kind: str, axis: np.ndarray, plane: np.ndarray | None, P: np.ndarray) -> np.ndarray:
    """The joint's axis held to the face it rests flush with: a drawer slides along the face's normal,
    a sliding panel within the face, and a hinge lies in it. The hand's path (the grasp P) tilts its
    axis as the hand turns and slides on the handle; the face, measured in depth before the part
    moves, does not. A hinge is the direction in the face that the grasp moves across
    (`_hinge_across`); a prismatic axis within PLANE_MAX_ANGLE of the normal or of the face's plane is
    moved onto it, and one further from both is unchanged."""
    if plane is None:
        return axis
    n = plane[:3]
    if kind == REVOLUTE:
        return _hinge_across(P, n, axis)
    off_plane = np.arcsin(min(abs(float(axis @ n)), 1.0))  # the axis' angle out of the face's plane
    if np.pi / 2 - off_plane <= PLANE_MAX_ANGLE:
        return n * np.sign(axis @ n)
    if off_plane <= PLANE_MAX_ANGLE:
        a = axis - (axis @ n) * n
        return a / np.linalg.norm(a)
    return axis


def _slides_in(P: np.ndarray, n: np.ndarray) -> bool:
    """Whether the grasp P stays in the face (normal n) as it moves: it leaves the face by less than
    SLIDE_RATIO of its travel along it. A hinge in the face swings the grasp out of the face at least
    as far as along it (r sin θ ≥ r(1 − cos θ) up to 90°), and a hinge in the face beside it (a lid
    measured on its box's front) still leaves it by tan(θ/2) of that; a sliding panel does not."""
    out, along = _out_and_along(P, n)
    return bool(out < SLIDE_RATIO * along)


def _pulled_out(P: np.ndarray, n: np.ndarray, swing: float) -> bool:
    """Whether the grasp P, which a circle explains with a swing of `swing` rad, leaves its face (normal
    n) straight along the normal instead. A point turning by θ about a hinge in the face moves out of
    the face by r sin θ and along it by r(1 − cos θ): its path turns off the normal by θ/2 (45° and more
    past a quarter turn). A drawer's path, bowed by the hand's grip into an arc, keeps to the normal:
    it is pulled out when it turns off it by less than PULL_SHARE of what a hinge would."""
    out, along = _out_and_along(P, n)
    return bool(np.arctan2(along, out) < PULL_SHARE * min(swing, np.pi / 2) / 2)


def _out_and_along(P: np.ndarray, n: np.ndarray) -> tuple[float, float]:
    """How far the grasp P moves from its first point at most: out of the face (normal n), and within it."""
    D = P - P[0]
    h = D @ n
    return float(np.abs(h).max()), float(np.linalg.norm(D - np.outer(h, n), axis=1).max())


def _hinge_across(P: np.ndarray, n: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """The hinge in the face (normal n) that the grasp P moves across: a point turning about an axis
    moves perpendicular to it, so every displacement P_i − P_0 is perpendicular to the hinge, and the
    hinge lies in the face. It is the direction in the face's plane least along the displacements (the
    smallest eigenvector of their 2×2 scatter there), signed like `axis`. Unlike a circle's normal it
    needs no curvature, so the short, noisy or sliding arc of a flap's or lid's handle fixes it too."""
    E = np.stack(_plane_basis(n), axis=1)  # (3, 2)
    D = (P - P[0]) @ E
    a = E @ np.linalg.eigh(D.T @ D)[1][:, 0]
    return a * (1.0 if a @ axis >= 0 else -1.0)


def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane normal to the unit vector n."""
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _principal(X: np.ndarray) -> np.ndarray:
    return np.linalg.svd(X - X.mean(0), full_matrices=False)[2]


def _line(P: np.ndarray):
    return P.mean(0), _principal(P)[0]


def _line_distance(P: np.ndarray, model) -> np.ndarray:
    c, d = model
    r = P - c
    return np.linalg.norm(r - np.outer(r @ d, d), axis=1)


def _circle(P: np.ndarray, n: np.ndarray | None = None):
    """Centre, unit normal and radius of the circle through P (least squares: plane, then Kåsa fit);
    with `n`, the circle about that normal."""
    c = P.mean(0)
    if n is None:
        e1, e2, n = _principal(P)
    else:
        e1, e2 = _plane_basis(n)
    x, y = (P - c) @ e1, (P - c) @ e2
    A = np.stack([2 * x, 2 * y, np.ones_like(x)], axis=1)
    (a, b, k), *_ = np.linalg.lstsq(A, x * x + y * y, rcond=None)
    r2 = k + a * a + b * b
    if not np.isfinite(r2) or r2 <= 0:
        return None
    return c + a * e1 + b * e2, n, float(np.sqrt(r2))


def _circle_distance(P: np.ndarray, model) -> np.ndarray:
    centre, n, r = model
    q = P - centre
    h = q @ n
    radial = np.linalg.norm(q - np.outer(h, n), axis=1) - r
    return np.hypot(h, radial)


def _circle_angles(P: np.ndarray, model) -> np.ndarray:
    centre, n, _ = model
    q = P - centre
    e1 = q[0] - (q[0] @ n) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return np.unwrap(np.arctan2(q @ e2, q @ e1))


def _runs(inlier: np.ndarray) -> list[np.ndarray]:
    """The runs of inlier indices in which at most MAX_GAP consecutive samples miss."""
    idx = np.flatnonzero(inlier)
    if not len(idx):
        return []
    return np.split(idx, np.flatnonzero(np.diff(idx) > MAX_GAP + 1) + 1)


def _run(inlier: np.ndarray, from_start: bool) -> np.ndarray:
    """The stretch a model explains: the run that begins at the first samples (`from_start`: the
    motion starts at the grasp), or else the longest run."""
    runs = _runs(inlier)
    if from_start:
        return runs[0] if runs and runs[0][0] <= MAX_GAP else np.zeros(0, int)
    return max(runs, key=len, default=np.zeros(0, int))


def _travel(kind: str, P: np.ndarray, model) -> float:
    """How far the stretch moves along the model: length along the line, or arc length."""
    if kind == PRISMATIC:
        return float(np.ptp((P - model[0]) @ model[1]))
    return float(np.ptp(_circle_angles(P, model)) * model[2])


def _stretch(kind: str, P: np.ndarray, tol: float, rng: np.random.Generator, from_start: bool):
    """The model of `kind` whose stretch (`_run`) travels furthest: (model, indices) or None."""
    fit, dist, m = (_line, _line_distance, 2) if kind == PRISMATIC else (_circle, _circle_distance, 3)
    best, best_travel = None, 0.0
    for _ in range(RANSAC_ITERATIONS):
        sample = np.sort(rng.choice(len(P), m, replace=False))
        if np.min(np.linalg.norm(np.diff(P[sample], axis=0), axis=1)) < 2 * tol:
            continue
        model = fit(P[sample])
        if model is None or (kind == REVOLUTE and not RADIUS_RANGE[0] <= model[2] <= RADIUS_RANGE[1]):
            continue
        run = _run(dist(P, model) < tol, from_start)
        if len(run) < m + 2:
            continue
        model = fit(P[run])  # least squares on the stretch
        if model is None or (kind == REVOLUTE and not RADIUS_RANGE[0] <= model[2] <= RADIUS_RANGE[1]):
            continue
        run = _run(dist(P, model) < tol, from_start)
        if len(run) < m + 2:
            continue
        travel = _travel(kind, P[run], model)
        if travel > best_travel:
            best, best_travel = (fit(P[run]), run), travel
    return best


def _grasp(P: np.ndarray, still: float) -> slice:
    """The samples of one grasp: from the hand's first rest that follows a motion (where the reach
    ends) to the end of its next rest (the release, or a hold before the part is moved back). A rest is
    REST_FRAMES + 1 samples whose first two and last two samples' means lie within `still`. A hand at
    rest from the start (left in view) reaches from there, so that rest is not the grasp. All samples
    when there is no such rest."""
    n = REST_FRAMES + 1
    ends = 0.5 * (P[:-1] + P[1:])  # means of consecutive pairs: the jitter of one sample halves
    rest = np.linalg.norm(ends[n - 2:] - ends[: len(ends) - n + 2], axis=1) < still
    moving = np.flatnonzero(~rest)
    if not len(moving) or not rest[moving[0]:].any():
        return slice(0, len(P))
    start = moving[0] + int(np.argmax(rest[moving[0]:]))
    after = np.flatnonzero(~rest[start:])  # the part's motion, then the next rest
    if not len(after):
        return slice(start, len(P))
    moved = start + after[0]
    if not rest[moved:].any():
        return slice(start, len(P))
    return slice(start, moved + int(np.argmax(rest[moved:])) + n)


def joint_from_hand(p_w: np.ndarray, min_swing: float, tol: float = TOL, min_travel: float = MIN_TRAVEL,
                    seed: int = 0, plane: np.ndarray | None = None) -> JointEstimate | None:
    """The joint the hand's trajectory p_w (T, 3) (NaN rows: no hand point) traces while it grasps, with
    θ for all T frames (held at the stretch's ends outside it); None when no stretch of one model
    travels `min_travel` metres. With the face the part rests flush with (`plane`, see `grasp_face`),
    an axis close to it is held to it (`_held_to_face`).

    The motion is looked for from the grasp (`_grasp`) on. A hand that takes hold and pulls at once
    never rests before the motion, so its first rest is the release: when nothing is found after it,
    the grasp is where the reach ends, the hand's point furthest from where it came into view before
    that rest. What is found after such a rest may be the hand leaving the view: a stretch that runs
    until the hand's last points (within MAX_GAP). The grasp is then where the reach first slows to a
    step under `tol`: a swing can carry the hand further from where it came into view than the reach
    did. Either joint is not held to `plane`: the face was looked for around the first rest, which was
    then where the part had moved to, not where it rested.

    Type: a circle always explains a line's stretch too (with a wide radius), so the circle's stretch is
    typed revolute only when it swings at least `min_swing` rad and a line leaves residuals over
    LINE_RATIO times the circle's on it, and, with the face, leaves the face (`_slides_in`: a sliding
    panel's grasp that the hand bows out of the face fits a circle too) and, unless a line explains it
    within `tol`, turns off the face's normal as a hinge in the face would (`_pulled_out`: so does a
    drawer's, bowed across the pull). A prismatic grasp whose points spread across the line by more
    than LINE_SPREAD of their spread along it gives None."""
    p_w = np.asarray(p_w, dtype=float)
    frames = np.flatnonzero(np.all(np.isfinite(p_w), axis=1))
    if len(frames) < 5:
        return None
    grasp = _grasp(p_w[frames], tol)
    fit = dict(min_swing=min_swing, tol=tol, min_travel=min_travel, seed=seed, plane=plane)
    joint = _joint_in(p_w, frames[grasp], from_start=grasp.start > 0, **fit)
    # A stretch that runs until the hand's last points is the hand leaving the view after letting go.
    left = joint is not None and grasp.start > 0 and joint.posed[-1] >= frames[-1] - MAX_GAP
    if (joint is None or left) and grasp.start > 0:
        reach = p_w[frames[: grasp.start + 1]]
        turn = int(np.argmax(np.linalg.norm(reach - reach[0], axis=1)))
        if left:  # a swing may carry the hand further from where it came in than the reach did
            slow = np.flatnonzero(np.linalg.norm(np.diff(reach, axis=0), axis=1) < tol)
            turn = int(slow[0]) + 1 if len(slow) else turn
        before = _joint_in(p_w, frames[turn: grasp.start + REST_FRAMES + 1], from_start=True,
                           **dict(fit, plane=None))
        joint = before if before is not None else joint
    return joint


def _joint_in(p_w: np.ndarray, frames: np.ndarray, from_start: bool, min_swing: float, tol: float,
              min_travel: float, seed: int, plane: np.ndarray | None) -> JointEstimate | None:
    """The joint of the stretch of p_w[frames] that one model explains (`_run`); see
    `joint_from_hand`."""
    if len(frames) < 5:
        return None
    P = p_w[frames]
    rng = np.random.default_rng(seed)
    found = {k: _stretch(k, P, tol, rng, from_start) for k in (PRISMATIC, REVOLUTE)}
    found = {k: v for k, v in found.items() if v is not None and _travel(k, P[v[1]], v[0]) >= min_travel}
    if not found:
        return None
    kind, slides = PRISMATIC, False
    if REVOLUTE in found:
        circle, run = found[REVOLUTE]
        Q = P[run]
        rms_circle = np.sqrt(np.mean(_circle_distance(Q, circle) ** 2))
        rms_line = np.sqrt(np.mean(_line_distance(Q, _line(Q)) ** 2))
        swing = np.ptp(_circle_angles(Q, circle))
        if (swing >= min_swing and rms_line > LINE_RATIO * rms_circle) or PRISMATIC not in found:
            kind = REVOLUTE
        if kind == REVOLUTE and plane is not None and _slides_in(Q, plane[:3]):
            kind, slides = PRISMATIC, True
        elif kind == REVOLUTE and plane is not None and rms_line < tol and _pulled_out(Q, plane[:3], swing):
            kind = PRISMATIC
        if kind == PRISMATIC and PRISMATIC not in found:
            found[PRISMATIC] = (_line(Q), run)
    model, run = found[kind]
    if kind == PRISMATIC and REVOLUTE in found and len(found[REVOLUTE][1]) > len(run):
        run = found[REVOLUTE][1]  # the same grasp, found longer by the circle: its line is the joint
        model = _line(P[run])
    Q = P[run]
    if kind == PRISMATIC:
        D = Q - Q.mean(0)
        if slides:  # a sliding panel's grasp, bent out of the face by the hand: its spread within the face
            D = D - np.outer(D @ plane[:3], plane[:3])
        spread = np.linalg.svd(D, compute_uv=False)
        if spread[1] > LINE_SPREAD * spread[0]:
            return None  # the hand did not move along a line: no joint it can tell
        axis = _held_to_face(kind, model[1], plane, Q)
        theta_run = (Q - Q[0]) @ axis
    else:
        axis = _held_to_face(kind, model[1], plane, Q)
        model = _circle(Q, axis) or (model[0], axis, model[2])
        centre, axis, _ = model
        theta_run = _circle_angles(Q, model)
        theta_run = theta_run - theta_run[0]
    if theta_run[np.argmax(np.abs(theta_run))] < 0:  # opening is positive θ
        axis, theta_run = -axis, -theta_run
    thetas = np.interp(np.arange(len(p_w)), frames[run], theta_run)
    if kind == PRISMATIC:
        origin, twist = Q[0].copy(), np.concatenate([np.zeros(3), axis])
    else:
        origin = centre + axis * np.dot(axis, Q[0] - centre)
        twist = np.concatenate([axis, -np.cross(axis, origin)])
    return JointEstimate(type=kind, axis=axis, origin=origin, twist=twist, thetas=thetas, posed=frames[run])
