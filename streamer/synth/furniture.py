"""Furniture of the generated rooms, built in its own frame F (x to the viewer's right along the front, y
into the furniture, z up; the front face at y = 0): carcasses, articulated fronts with handles
(doors, flaps, drawers, sliding panels, lids; each a `Part`), runs of cabinets and static clutter.

An articulated part's pieces are stored at rest (θ = 0, closed); `Part.T(θ)` = exp(ξ θ) moves them, θ
in rad (revolute) or m (prismatic).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import textures as tx
from .geometry import STATIC, Piece, apply, box, cylinder_z, rot_axis, rt
from .materials import Material, palette


def joint_transform(type_: str, origin, axis, theta: float) -> np.ndarray:
    """exp(ξθ) in world coordinates: a rotation by θ about the line (origin, axis), or a shift θ·axis."""
    axis = np.asarray(axis, float)
    if type_ == "revolute":
        R = rot_axis(axis, theta)
        o = np.asarray(origin, float)
        return rt(R, o - R @ o)
    return rt(None, axis * theta)


@dataclass
class Part:
    name: str
    type: str  # "revolute" | "prismatic"
    origin: np.ndarray  # a point on the axis (world)
    axis: np.ndarray  # unit axis (world); θ > 0 opens
    limit: float  # largest opening (rad or m)
    handle: np.ndarray  # grasp point at rest (centre of the handle bar)
    bar: np.ndarray  # unit direction of the handle bar
    normal: np.ndarray  # outward normal of the front at rest (points to where the person stands)
    center: np.ndarray  # centre of the front panel at rest
    width: float  # size of the front (m), to choose a viewing distance
    height: float
    kind: str = "matte"  # appearance of the front (Material.kind)
    pieces: list[int] = field(default_factory=list)

    def T(self, theta: float) -> np.ndarray:
        return joint_transform(self.type, self.origin, self.axis, theta)

    def twist(self) -> np.ndarray:
        """ξ = (ω, v) with exp(ξθ) = T(θ): revolute ω = a, v = −a × p; prismatic ω = 0, v = a."""
        if self.type == "revolute":
            return np.concatenate([self.axis, -np.cross(self.axis, self.origin)])
        return np.concatenate([np.zeros(3), self.axis])


class Builder:
    """Collects a room's pieces, parts and materials (the style's `palette`) as furniture is added."""

    def __init__(self, rng: np.random.Generator, style: str, hard: bool):
        self.rng = rng
        self.style = style
        self.hard = hard
        self.ab = tx.AtlasBuilder()
        self.mats: list[Material] = []
        self.pieces: list[Piece] = []
        self.parts: list[Part] = []
        self.pal = palette(style, rng, self.ab, self.mats)
        self.counts: dict[str, int] = {}

    # -- pieces in a furniture frame F (T_wF: rotation about z + translation)
    def add_box(self, T_wF, lo, hi, material, owner=STATIC) -> int:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        c = apply(T_wF, (lo + hi) / 2)
        self.pieces.append(box(c, hi - lo, T_wF[:3, :3], material, owner))
        return len(self.pieces) - 1

    def front_material(self) -> int:
        return int(self.rng.choice(self.pal["front"]))

    def name(self, base: str) -> str:
        self.counts[base] = self.counts.get(base, 0) + 1
        return f"{base}_{self.counts[base]}"

    def hard_kind(self) -> str | None:
        """In `hard`, about 40 % of the fronts are dark, metal, glass or textureless."""
        if self.hard and self.rng.random() < 0.4:
            return str(self.rng.choice(["dark", "metal", "glass", "plain"]))
        return None

    # -- articulated fronts inside a cell [x0, x0+w] × [z0, z0+h] of a carcass front (y = 0)
    def front(self, T_wF, kind: str, x0, z0, w, h, depth, wall_cabinet=False) -> None:
        t = 0.019  # panel thickness
        gap = 0.003
        x0, z0, w, h = x0 + gap, z0 + gap, w - 2 * gap, h - 2 * gap
        hk = self.hard_kind()
        m = self.pal[hk] if hk else self.front_material()
        handle_m = self.pal["handle_dark"] if self.rng.random() < 0.3 else self.pal["handle"]
        R = T_wF[:3, :3]
        k = len(self.parts)
        pieces = [self.add_box(T_wF, [x0, -t, z0], [x0 + w, 0, z0 + h], m, k)]
        L = min(0.14, 0.6 * (w if kind in ("drawer", "flap_down", "lid") else h))
        if kind in ("door_left", "door_right", "slide_left", "slide_right"):
            hx = x0 + w - 0.05 if kind in ("door_left", "slide_right") else x0 + 0.05
            if wall_cabinet:
                hz = z0 + 0.12
            elif z0 + h > 1.3:
                hz = float(np.clip(1.05, z0 + 0.1, z0 + h - 0.1))
            else:
                hz = z0 + h - 0.12
            grasp = np.array([hx, -t - 0.035, hz])
            bar = np.array([0.0, 0.0, 1.0])
        else:
            hz = z0 + h - 0.07 if kind == "flap_down" else z0 + 0.65 * h
            grasp = np.array([x0 + w / 2, -t - 0.035, hz])
            bar = np.array([1.0, 0.0, 0.0])
        # bar and two standoffs
        half = bar * L / 2
        pieces.append(
            self.add_box(
                T_wF,
                grasp - half - [0.007, 0.007, 0.007] + bar * 0.007,
                grasp + half + [0.007, 0.007, 0.007] - bar * 0.007,
                handle_m,
                k,
            )
        )
        for s in (-1, 1):
            c = grasp + s * half * 0.8
            pieces.append(
                self.add_box(T_wF, c + [-0.006, 0.0, -0.006], c + [0.006, 0.035, 0.006], handle_m, k)
            )
        normal = -R[:, 1]
        if kind == "drawer":  # the drawer box slides with its front
            dd = min(depth - 0.04, 0.5)
            ins = 0.015
            bm = self.pal["carcass"]
            pieces.append(self.add_box(T_wF, [x0 + ins, 0, z0 + 0.02], [x0 + w - ins, dd, z0 + 0.032], bm, k))
            for xs in (x0 + ins, x0 + w - ins - 0.012):
                pieces.append(self.add_box(T_wF, [xs, 0, z0 + 0.02], [xs + 0.012, dd, z0 + h * 0.75], bm, k))
            pieces.append(
                self.add_box(
                    T_wF, [x0 + ins, dd - 0.012, z0 + 0.02], [x0 + w - ins, dd, z0 + h * 0.75], bm, k
                )
            )
            if self.rng.random() < 0.7:  # something inside
                cm = int(self.rng.choice(self.pal["box"]))
                bw, bd = self.rng.uniform(0.08, 0.4 * w), self.rng.uniform(0.08, 0.5 * dd)
                bx = x0 + self.rng.uniform(0.03, max(w - bw - 0.03, 0.031))
                pieces.append(
                    self.add_box(T_wF, [bx, 0.03, z0 + 0.032], [bx + bw, 0.03 + bd, z0 + 0.032 + 0.06], cm, k)
                )
            axis, origin, typ = normal, apply(T_wF, [x0 + w / 2, 0, z0 + h / 2]), "prismatic"
            limit = float(min(0.45, 0.9 * dd))
            base = "drawer"
        elif kind in ("slide_left", "slide_right"):
            # sliding panels run on an outer track: shift the panel forward by one thickness
            sgn = -1.0 if kind == "slide_left" else 1.0
            axis, origin, typ = R[:, 0] * sgn, apply(T_wF, [x0 + w / 2, -t, z0 + h / 2]), "prismatic"
            limit = float(min(0.5, 0.85 * w))
            base = "sliding_door"
        elif kind == "door_left":  # hinge on the left edge, vertical
            axis, origin, typ = -R[:, 2], apply(T_wF, [x0 - gap, 0, 0]), "revolute"
            limit, base = np.deg2rad(100), "door"
        elif kind == "door_right":
            axis, origin, typ = R[:, 2], apply(T_wF, [x0 + w + gap, 0, 0]), "revolute"
            limit, base = np.deg2rad(100), "door"
        elif kind == "flap_down":  # horizontal hinge at the bottom edge (oven door, bureau flap)
            axis, origin, typ = R[:, 0], apply(T_wF, [0, 0, z0 - gap]), "revolute"
            limit, base = np.deg2rad(90), "flap"
        else:
            raise ValueError(kind)
        if kind.startswith("slide"):
            # move the panel and its handle one thickness forward (outer track)
            for pi in pieces:
                self.pieces[pi].V -= R[:, 1] * (t + 0.004)
                self.pieces[pi].L_T_r = self.pieces[pi].L_T_r @ rt(None, R[:, 1] * (t + 0.004))
            grasp = grasp - [0, t + 0.004, 0]
        self.parts.append(
            Part(
                name=self.name(base),
                type=typ,
                origin=np.asarray(origin, float),
                axis=np.asarray(axis, float),
                limit=float(limit),
                handle=apply(T_wF, grasp),
                bar=R @ bar,
                normal=normal,
                center=apply(T_wF, [x0 + w / 2, -t / 2, z0 + h / 2]),
                width=w,
                height=h,
                kind=self.mats[m].kind,
                pieces=pieces,
            )
        )

    def lid(self, T_wF, x0, w, D, H) -> None:
        """A chest lid hinged at the back top edge, opening upwards."""
        t = 0.02
        hk = self.hard_kind()
        m = self.pal[hk] if hk else self.front_material()
        k = len(self.parts)
        R = T_wF[:3, :3]
        pieces = [self.add_box(T_wF, [x0, -0.01, H], [x0 + w, D, H + t], m, k)]
        grasp = np.array([x0 + w / 2, -0.01 - 0.035, H - 0.02])
        L = 0.14
        pieces.append(
            self.add_box(
                T_wF, grasp - [L / 2, 0.007, 0.007], grasp + [L / 2, 0.007, 0.007], self.pal["handle"], k
            )
        )
        for s in (-1, 1):
            c = grasp + [s * L * 0.4, 0, 0]
            pieces.append(
                self.add_box(T_wF, c + [-0.006, 0, -0.006], c + [0.006, 0.035, 0.006], self.pal["handle"], k)
            )
        self.parts.append(
            Part(
                name=self.name("lid"),
                type="revolute",
                origin=apply(T_wF, [0, D, H]),
                axis=-R[:, 0],
                limit=float(np.deg2rad(95)),
                handle=apply(T_wF, grasp),
                bar=R[:, 0],
                normal=-R[:, 1],
                center=apply(T_wF, [x0 + w / 2, D / 2, H + t / 2]),
                width=w,
                height=D,
                kind=self.mats[m].kind,
                pieces=pieces,
            )
        )

    def carcass(self, T_wF, W, D, H, z0=0.0, shelf=True, plinth=0.0) -> None:
        c, b = self.pal["carcass"], 0.018
        self.add_box(T_wF, [0, 0, z0], [b, D, z0 + H], c)
        self.add_box(T_wF, [W - b, 0, z0], [W, D, z0 + H], c)
        self.add_box(T_wF, [0, 0, z0 + H - b], [W, D, z0 + H], c)
        self.add_box(T_wF, [0, 0, z0], [W, D, z0 + plinth + b], c)
        self.add_box(T_wF, [0, D - b, z0], [W, D, z0 + H], c)
        if shelf and H > 0.5:
            self.add_box(T_wF, [b, 0.02, z0 + H * 0.5], [W - b, D - b, z0 + H * 0.5 + b], c)

    def clutter_on(self, T_wF, x_lo, x_hi, y_lo, y_hi, z, n) -> None:
        """Boxes and bottles standing on a surface (countertop, shelf, table)."""
        rng = self.rng
        for _ in range(n):
            if rng.random() < 0.6:
                w, d, h = rng.uniform(0.08, 0.3), rng.uniform(0.08, 0.25), rng.uniform(0.06, 0.3)
                x = rng.uniform(x_lo, max(x_hi - w, x_lo + 1e-3))
                y = rng.uniform(y_lo, max(y_hi - d, y_lo + 1e-3))
                self.add_box(T_wF, [x, y, z], [x + w, y + d, z + h], int(rng.choice(self.pal["box"])))
            else:
                r, h = rng.uniform(0.03, 0.05), rng.uniform(0.15, 0.3)
                p = apply(
                    T_wF, [rng.uniform(x_lo + r, x_hi - r), rng.uniform(y_lo + r, max(y_hi - r, y_lo + r)), z]
                )
                self.pieces.append(cylinder_z(p, r, h, int(rng.choice(self.pal["bottle"]))))


def base_run(b: Builder, T_wF, cells, D, H, counter=True, z0=0.0, wall_cabinet=False) -> float:
    """A run of cabinets side by side; `cells` is a list of (width, [(kind, rel_z0, rel_h), ...])."""
    x = 0.0
    for w, fronts in cells:
        T = T_wF @ rt(None, [x, 0, 0])
        b.carcass(T, w, D, H, z0=z0, plinth=0.08 if z0 == 0 and not wall_cabinet else 0.0)
        for kind, rz, rh in fronts:
            if kind == "door_pair":
                b.front(T, "door_left", 0.0, z0 + rz * H, w / 2, rh * H, D, wall_cabinet)
                b.front(T, "door_right", w / 2, z0 + rz * H, w / 2, rh * H, D, wall_cabinet)
            elif kind == "slide_pair":
                b.front(T, "slide_right", 0.0, z0 + rz * H, w / 2 + 0.01, rh * H, D)
                b.front(T, "slide_left", w / 2 - 0.01, z0 + rz * H, w / 2, rh * H, D)
            else:
                b.front(T, kind, 0.0, z0 + rz * H, w, rh * H, D, wall_cabinet)
        x += w
    if counter:
        b.add_box(T_wF, [-0.01, -0.03, z0 + H], [x + 0.01, D + 0.0, z0 + H + 0.035], b.pal["counter"])
        b.clutter_on(T_wF, 0.05, x - 0.05, 0.1, D - 0.05, z0 + H + 0.035, int(b.rng.integers(2, 6)))
    return x
