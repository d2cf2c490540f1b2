"""CPU ray casting with Open3D's RaycastingScene: z-depth, per-pixel owner (static / part / hand),
textured Lambert + Blinn-Phong shading from fixed room lights (so colour is view-independent except
for highlights).

All static pieces form one mesh and every articulated part another, so a ray's geometry id names its
owner and its primitive id its triangle; texture coordinates are stored per triangle corner and
interpolated with the hit's barycentric coordinates. The hand (rebuilt every frame) joins the scene
for the one full-frame cast; its pixels are cast again without it to know what it hides (the part's
pixels behind the hand), and shadow rays towards the lamp around it darken what it shades.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import HAND, STATIC, Piece, apply
from .scene import Scene
from .textures import TEX


def _o3d():
    try:
        import open3d as o3d
    except ImportError as e:  # pragma: no cover - open3d is a core dependency
        raise ImportError(
            "artistream synth needs open3d (pip install open3d; on Debian also apt-get install libusb-1.0-0)"
        ) from e
    return o3d


@dataclass
class RenderOut:
    z: np.ndarray  # (H, W) float32 z-depth in m, inf where no surface
    color: np.ndarray  # (H, W, 3) float32 linear-ish RGB in [0, ~1.3]
    owner: np.ndarray  # (H, W) int16: -1 static, -2 hand, k part index, -3 nothing
    material: np.ndarray  # (H, W) int16, -1 where nothing
    cos_in: np.ndarray  # (H, W) float32 |cos| of the incidence angle
    behind_hand: np.ndarray  # (H, W) int16 owner of the surface behind hand pixels (-3 elsewhere)


@dataclass
class _Mesh:
    """Pieces merged into one mesh, with per-triangle material and per-corner texture coordinates."""

    V: np.ndarray  # (n, 3) float32
    F: np.ndarray  # (m, 3) uint32
    uv: np.ndarray  # (m, 3, 2) float32 (tile units, or [0,1] for fitted materials)
    mat: np.ndarray  # (m,) int16
    N: np.ndarray | None  # (n, 3) smooth vertex normals or None (flat)


def _tri_uv(p: Piece, fit: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Corner uvs of every triangle: box-style projection onto the texture frame's face that the
    triangle's normal points to (exact for boxes, triplanar for round pieces)."""
    V_l = apply(p.L_T_r, p.V)
    tri = V_l[p.F]  # (m, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ax = np.argmax(np.abs(n), 1)
    a_idx = (ax == 0).astype(np.int64)  # first in-face axis: x unless it is an x-face
    b_idx = np.where(ax == 2, 1, 2)
    r = np.arange(len(ax))
    a = tri[r, :, a_idx]  # (m, 3)
    b = tri[r, :, b_idx]
    ha = p.half[a_idx][:, None]
    hb = p.half[b_idx][:, None]
    if fit[p.material]:
        u, v = (a + ha) / (2 * ha), 1 - (b + hb) / (2 * hb)
    else:
        s = scale[p.material]
        u, v = a / s, -b / s
    return np.stack([u, v], -1).astype(np.float32)


def _uv_basis(uv: np.ndarray) -> np.ndarray:
    """(m, 3, 2) corner uvs -> (m, 6) [uv0, uv1 - uv0, uv2 - uv0]: uv = uv0 + b1 du1 + b2 du2."""
    return np.concatenate([uv[:, 0], uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]], 1).astype(np.float32)


def _merge(pieces: list[Piece], fit, scale, smooth: bool = False) -> _Mesh:
    Vs, Fs, uvs, mats, Ns = [], [], [], [], []
    off = 0
    for p in pieces:
        Vs.append(p.V)
        Fs.append(p.F + off)
        off += len(p.V)
        uvs.append(_tri_uv(p, fit, scale))
        mats.append(np.full(len(p.F), p.material, np.int16))
        if smooth:
            Ns.append(p.N if p.N is not None else np.zeros_like(p.V))
    return _Mesh(
        np.concatenate(Vs).astype(np.float32),
        np.concatenate(Fs).astype(np.uint32),
        np.concatenate(uvs),
        np.concatenate(mats),
        np.concatenate(Ns).astype(np.float32) if smooth else None,
    )


class Renderer:
    def __init__(self, scene: Scene, K: np.ndarray, size: tuple[int, int]):
        self.o3d = _o3d()
        self.scene = scene
        self.K = np.asarray(K, float)
        self.W, self.H = size
        u, v = np.meshgrid(np.arange(self.W, dtype=np.float64), np.arange(self.H, dtype=np.float64))
        # camera-frame ray directions with unit z: t_hit is then the z-depth directly
        self.d_c = (
            np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
            .reshape(-1, 3)
            .astype(np.float32)
        )
        self.inv_dn = (1.0 / np.sqrt((self.d_c**2).sum(1))).astype(np.float32)
        # Open3D puts pixel centres at +0.5; OpenCV (our K) at integers: shift the principal point
        K5 = self.K.copy()
        K5[0, 2] += 0.5
        K5[1, 2] += 0.5
        self.K_o3d = self.o3d.core.Tensor(K5)
        mats = scene.materials
        self.m_fit = np.array([m.fit for m in mats])
        self.m_scale = np.array([m.scale for m in mats], np.float32)
        self.m_spec = np.array([m.spec for m in mats], np.float32)
        self.m_shin = np.array([m.shininess for m in mats], np.float32)
        self.m_origin = scene.atlas.origins[[m.tex for m in mats]].astype(np.float32)
        # group 0: everything static; group 1 + k: articulated part k (at rest)
        self.groups = [_merge([p for p in scene.pieces if p.owner == STATIC], self.m_fit, self.m_scale)]
        for k in range(len(scene.parts)):
            self.groups.append(_merge([p for p in scene.pieces if p.owner == k], self.m_fit, self.m_scale))
        self.group_owner = np.array([STATIC] + list(range(len(scene.parts))), np.int16)
        self.tri_offset = np.cumsum([0] + [len(g.F) for g in self.groups[:-1]]).astype(np.int64)
        self.all_uv = _uv_basis(np.concatenate([g.uv for g in self.groups]))
        self.all_mat = np.concatenate([g.mat for g in self.groups]).astype(np.int64)
        self._cache = None

    def _build(self, meshes: list[tuple[np.ndarray, np.ndarray]]):
        o3d = self.o3d
        rs = o3d.t.geometry.RaycastingScene()
        for V, F in meshes:
            rs.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F))
        return rs

    def _scene_for(self, thetas: np.ndarray):
        key = tuple(np.round(thetas, 12))
        if self._cache is None or self._cache[0] != key:
            meshes = [(self.groups[0].V, self.groups[0].F)]
            for k, g in enumerate(self.groups[1:]):
                T = self.scene.parts[k].T(float(thetas[k])) if thetas[k] != 0 else np.eye(4)
                meshes.append((apply(T, g.V).astype(np.float32), g.F))
            self._cache = (key, self._build(meshes), meshes)
        return self._cache[1], self._cache[2]

    def render(self, T_wc: np.ndarray, thetas: np.ndarray, hand: list[Piece] | None) -> RenderOut:
        """Everything is computed over the full frame (indoors nearly every ray hits something), which
        avoids compacting and scattering back a dozen arrays."""
        o3d = self.o3d
        H, W = self.H, self.W
        rs_scene, meshes = self._scene_for(thetas)
        hand_mesh = _merge(hand, self.m_fit, self.m_scale, smooth=True) if hand else None
        # the hand joins the scene for one cast; what it hides is cast again, for its pixels only
        rs = self._build([*meshes, (hand_mesh.V, hand_mesh.F)]) if hand_mesh is not None else rs_scene
        rays_t = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            self.K_o3d, o3d.core.Tensor(np.linalg.inv(T_wc)), W, H
        )
        res = rs.cast_rays(rays_t)
        rays = rays_t.numpy().reshape(-1, 6)
        t = res["t_hit"].numpy().reshape(-1)
        gid = res["geometry_ids"].numpy().reshape(-1).astype(np.int64)
        prim = res["primitive_ids"].numpy().reshape(-1).astype(np.int64)
        bary = res["primitive_uvs"].numpy().reshape(-1, 2)
        nrm = res["primitive_normals"].numpy().reshape(-1, 3)
        hit = np.isfinite(t)
        miss = ~hit
        any_miss = bool(miss.any())
        if any_miss:  # invalid ids: point them at triangle 0 and mask the result afterwards
            gid[miss] = 0
            prim[miss] = 0
        hsel = np.flatnonzero(gid == len(meshes)) if hand_mesh is not None else np.zeros(0, np.int64)
        hprim = prim[hsel]
        gid[hsel] = 0
        prim[hsel] = 0
        owner = self.group_owner[gid]
        behind = np.full(H * W, -3, np.int16)
        hres = None
        if len(hsel):
            under = rs_scene.cast_rays(self.o3d.core.Tensor(np.ascontiguousarray(rays[hsel])))
            ug = under["geometry_ids"].numpy().astype(np.int64)
            ok = np.isfinite(under["t_hit"].numpy())
            behind[hsel] = np.where(ok, self.group_owner[np.where(ok, ug, 0)], -3)
            v, u = np.divmod(hsel, W)
            hand_box = (int(u.min()), int(v.min()), int(u.max()) + 1, int(v.max()) + 1)
            hres = (self._build([(hand_mesh.V, hand_mesh.F)]), hand_box)
        tri = self.tri_offset[gid] + prim
        mat = self.all_mat[tri]
        uvc = self.all_uv[tri]
        if len(hsel):
            owner[hsel] = HAND
            mat[hsel] = hand_mesh.mat[hprim]
            uvc[hsel] = _uv_basis(hand_mesh.uv[hprim])
            f = hand_mesh.F[hprim]
            w1, w2 = bary[hsel, 0:1], bary[hsel, 1:2]
            N = hand_mesh.N
            ns = (1 - w1 - w2) * N[f[:, 0]] + w1 * N[f[:, 1]] + w2 * N[f[:, 2]]
            nrm[hsel] = ns / np.sqrt((ns * ns).sum(1, keepdims=True))
        if any_miss:
            owner[miss] = -3
        uv = uvc[:, 0:2] + bary[:, 0:1] * uvc[:, 2:4] + bary[:, 1:2] * uvc[:, 4:6]
        fit = self.m_fit[mat]
        uv = np.where(fit[:, None], np.clip(uv, 0, 1), uv - np.floor(uv))
        xy = self.m_origin[mat] + uv * np.float32(TEX - 1)
        # cv2.remap wants maps narrower than 32767: the frame's own shape
        albedo = cv2.remap(
            self.scene.atlas.image, xy[:, 0].reshape(H, W), xy[:, 1].reshape(H, W), cv2.INTER_LINEAR
        ).reshape(-1, 3)
        # shading: normals towards the viewer, point lights with soft falloff, ambient
        d = rays[:, 3:]
        ts = np.where(hit, t, 0).astype(np.float32)
        p_w = rays[:, :3] + d * ts[:, None]
        dot = np.einsum("ij,ij->i", nrm, d)
        nrm *= np.where(dot > 0, -1, 1).astype(np.float32)[:, None]
        cos_in = np.abs(dot) * self.inv_dn
        diff = np.float32(self.scene.ambient) + np.float32(self.scene.fill_power) * np.maximum(
            np.einsum("ij,j->i", nrm, self.scene.fill_dir.astype(np.float32)), 0
        )
        ks = self.m_spec[mat]
        shiny = np.flatnonzero(ks > 0)
        spec = np.zeros(len(shiny), np.float32)
        sh = self.m_shin[mat[shiny]]
        view = -d[shiny] * self.inv_dn[shiny, None]
        n_s = nrm[shiny]
        for Lp, pw in zip(self.scene.lights.astype(np.float32), self.scene.light_power, strict=True):
            lv = Lp - p_w
            r2 = np.einsum("ij,ij->i", lv, lv)
            inv_r = 1.0 / np.sqrt(r2)
            fall = np.float32(pw * 1.7) / (1 + r2 / np.float32(6.25))
            ndl = np.einsum("ij,ij->i", nrm, lv) * inv_r
            if hres is not None:  # the hand's shadow: only the lamp's light is blocked
                fall = fall * self._hand_shadow(hres[0], hres[1], p_w, nrm, lv, r2, owner)
            diff += fall * np.maximum(ndl, 0)
            if len(shiny):
                hv = lv[shiny] * inv_r[shiny, None] + view
                ndh = np.einsum("ij,ij->i", n_s, hv) / np.sqrt(np.einsum("ij,ij->i", hv, hv))
                spec += fall[shiny] * np.maximum(ndh, 0) ** sh * (ndl[shiny] > 0)
        color = albedo.astype(np.float32) * (diff * np.float32(1 / 255.0))[:, None]
        if len(shiny):
            color[shiny] += (self.m_spec[mat[shiny]] * spec)[:, None]
        material = mat.astype(np.int16)
        if any_miss:
            color[miss] = 0
            material[miss] = -1
            cos_in[miss] = 0
            t[miss] = np.inf
        return RenderOut(
            t.reshape(H, W),
            color.reshape(H, W, 3),
            owner.reshape(H, W),
            material.reshape(H, W),
            cos_in.reshape(H, W).astype(np.float32),
            behind.reshape(H, W),
        )

    def _hand_shadow(self, hand_rs, box, p_w, nrm, lv, r2, owner) -> np.ndarray:
        """1 where the lamp is visible, down to 0.3 where the hand blocks it. Shadow rays are cast at
        half resolution around the hand's image box (the lamp is overhead, so the shadow falls near
        the hand in the image) and interpolated, which also softens the shadow's edge."""
        u0, v0, u1, v1 = box
        H, W = self.H, self.W
        m = int(0.3 * max(u1 - u0, v1 - v0))
        u0, v0, u1, v1 = max(u0 - m, 0), max(v0 - m, 0), min(u1 + m, W), min(v1 + m, H)
        out = np.ones(H * W, np.float32)
        yy, xx = np.mgrid[v0:v1:2, u0:u1:2]
        idx = (yy * W + xx).ravel()
        surf = owner[idx] >= STATIC  # surfaces of the scene, not the hand itself nor the void
        if not surf.any():
            return out
        j = idx[surf]
        rays = np.concatenate([p_w[j] + nrm[j] * np.float32(2e-3), lv[j] / np.sqrt(r2[j])[:, None]], 1)
        t = hand_rs.cast_rays(self.o3d.core.Tensor(np.ascontiguousarray(rays, dtype=np.float32)))[
            "t_hit"
        ].numpy()
        small = np.ones(idx.shape, np.float32)
        small[np.flatnonzero(surf)[t * t < r2[j]]] = 0.3
        small = small.reshape(yy.shape)
        full = cv2.resize(small, (small.shape[1] * 2, small.shape[0] * 2), interpolation=cv2.INTER_LINEAR)
        full = full[: v1 - v0, : u1 - u0]
        region = out.reshape(H, W)[v0 : v0 + full.shape[0], u0 : u0 + full.shape[1]]
        region[:] = full
        out[owner == HAND] = 1.0
        return out


__all__ = ["Renderer", "RenderOut", "STATIC", "HAND"]
