"""Triangle-mesh primitives (boxes, capsules, ellipsoids) and rigid-motion helpers.

A `Piece` is one renderable mesh with its texture frame: `L_T_r` maps the piece's rest coordinates
(world coordinates at θ = 0 for articulated parts, hand coordinates for the hand) into the box-like
frame where the texture is laid out, `half` the half-extents of that frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STATIC = -1
HAND = -2


@dataclass
class Piece:
    V: np.ndarray  # (n, 3) float64 rest vertices
    F: np.ndarray  # (m, 3) uint32
    material: int
    owner: int  # STATIC, HAND or the articulated part index
    L_T_r: np.ndarray  # (4, 4) rest frame -> texture frame
    half: np.ndarray  # (3,) half extents of the texture frame
    N: np.ndarray | None = None  # (n, 3) smooth vertex normals (rest frame), None: flat shading


def rot_axis(axis, angle: float) -> np.ndarray:
    """Rodrigues: rotation by `angle` about the unit `axis`."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def rt(R=None, t=None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def inv(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


_BOX_F = np.array(
    [
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],
        [0, 1, 5],
        [0, 5, 4],
        [2, 3, 7],
        [2, 7, 6],
        [1, 2, 6],
        [1, 6, 5],
        [0, 4, 7],
        [0, 7, 3],
    ],
    np.uint32,
)


def box(center, size, R=None, material: int = 0, owner: int = STATIC) -> Piece:
    """An oriented box; its texture frame is the box itself (faces map to [0,1]² in "fit" mode)."""
    h = np.asarray(size, float) / 2
    c = (
        np.array(
            [
                [-1, -1, -1],
                [1, -1, -1],
                [1, 1, -1],
                [-1, 1, -1],
                [-1, -1, 1],
                [1, -1, 1],
                [1, 1, 1],
                [-1, 1, 1],
            ],
            float,
        )
        * h
    )
    R = np.eye(3) if R is None else np.asarray(R, float)
    V = c @ R.T + np.asarray(center, float)
    r_T_L = rt(R, center)
    return Piece(V, _BOX_F.copy(), material, owner, inv(r_T_L), h)


def capsule(
    p0,
    p1,
    r0: float,
    r1: float | None = None,
    material: int = 0,
    owner: int = HAND,
    n_around: int = 14,
    n_cap: int = 4,
) -> Piece:
    """A (tapered) capsule from p0 to p1 with smooth normals; texture frame along its axis."""
    r1 = r0 if r1 is None else r1
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    ax = p1 - p0
    L = float(np.linalg.norm(ax))
    z = ax / max(L, 1e-9)
    x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], 1)
    # rings: hemisphere at p0 (latitudes -90..0), hemisphere at p1 (0..90)
    lats = np.concatenate([np.linspace(-np.pi / 2, 0, n_cap + 1), np.linspace(0, np.pi / 2, n_cap + 1)])
    centers = np.concatenate([np.zeros(n_cap + 1), np.full(n_cap + 1, L)])
    radii = np.concatenate([np.full(n_cap + 1, r0), np.full(n_cap + 1, r1)])
    phi = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    verts, norms = [], []
    for lat, zc, r in zip(lats, centers, radii, strict=True):
        n = np.stack(
            [np.cos(lat) * np.cos(phi), np.cos(lat) * np.sin(phi), np.full_like(phi, np.sin(lat))], 1
        )
        verts.append(n * r + [0, 0, zc])
        norms.append(n)
    V = np.concatenate(verts)
    N = np.concatenate(norms)
    rings = len(lats)
    F = []
    for i in range(rings - 1):
        for j in range(n_around):
            a, b = i * n_around + j, i * n_around + (j + 1) % n_around
            c, d = a + n_around, b + n_around
            F += [[a, b, d], [a, d, c]]
    F = np.asarray(F, np.uint32)
    V = V @ R.T + p0
    N = N @ R.T
    r_T_L = rt(R, p0 + ax / 2)
    half = np.array([max(r0, r1), max(r0, r1), L / 2 + max(r0, r1)])
    return Piece(V, F, material, owner, inv(r_T_L), half, N)


def ellipsoid(
    center, radii, R=None, material: int = 0, owner: int = HAND, n_lat: int = 9, n_around: int = 16
) -> Piece:
    R = np.eye(3) if R is None else np.asarray(R, float)
    radii = np.asarray(radii, float)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat)
    phi = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    la, ph = np.meshgrid(lat, phi, indexing="ij")
    s = np.stack([np.cos(la) * np.cos(ph), np.cos(la) * np.sin(ph), np.sin(la)], -1).reshape(-1, 3)
    V = (s * radii) @ R.T + center
    N = s / radii
    N = (N / np.linalg.norm(N, axis=1, keepdims=True)) @ R.T
    F = []
    for i in range(n_lat - 1):
        for j in range(n_around):
            a, b = i * n_around + j, i * n_around + (j + 1) % n_around
            c, d = a + n_around, b + n_around
            F += [[a, b, d], [a, d, c]]
    return Piece(V, np.asarray(F, np.uint32), material, owner, inv(rt(R, center)), radii, N)


def cylinder_z(
    center_bottom, radius: float, height: float, material: int = 0, owner: int = STATIC, n_around: int = 16
) -> Piece:
    """An upright closed cylinder (bottles, bins, table legs), flat-shaded."""
    phi = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    ring = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], 1)
    c = np.asarray(center_bottom, float)
    V = np.concatenate([ring * radius + c, ring * radius + c + [0, 0, height], [c, c + [0, 0, height]]])
    N = np.concatenate([ring, ring, [[0, 0, -1], [0, 0, 1]]])
    n = n_around
    F = []
    for j in range(n):
        k = (j + 1) % n
        F += [[j, k, n + k], [j, n + k, n + j], [2 * n, k, j], [2 * n + 1, n + j, n + k]]
    r_T_L = rt(None, c + [0, 0, height / 2])
    # flat shading: the caps share the rim vertices, whose smooth normals would be radial
    del N
    return Piece(
        V, np.asarray(F, np.uint32), material, owner, inv(r_T_L), np.array([radius, radius, height / 2]), None
    )


def transform_piece(p: Piece, T: np.ndarray) -> Piece:
    """The same piece moved rigidly by T (texture frame moves with it)."""
    N = None if p.N is None else p.N @ T[:3, :3].T
    return Piece(apply(T, p.V), p.F, p.material, p.owner, p.L_T_r @ inv(T), p.half, N)
