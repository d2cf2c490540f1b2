"""Procedural rooms: furniture carrying articulated parts (doors, flaps, drawers, sliding panels,
lids) with handles, static clutter, and four styles (kitchen, lab, office, storage) that differ in
layout and materials.

World frame: z up, floor at z = 0, the room spans [0, Lx] × [0, Ly]. Furniture is built in its own
frame F (x to the viewer's right along the front, y into the furniture, z up; the front face at
y = 0) and placed against a wall. An articulated part's pieces are stored at rest (θ = 0, closed);
`Part.T(θ)` = exp(ξ θ) moves them, θ in rad (revolute) or m (prismatic).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import textures as tx
from .geometry import STATIC, Piece, apply, box, cylinder_z, rot_axis, rt

STYLES = ("kitchen", "lab", "office", "storage")


@dataclass
class Material:
    tex: int
    fit: bool = False  # texture stretched once over each face (print, posters) vs tiled
    scale: float = 0.5  # m per texture tile when tiled
    spec: float = 0.0  # Blinn-Phong specular weight (metal, glass, lacquer)
    shininess: float = 40.0
    dropout: float = 0.0  # fraction of pixels where the ToF sensor returns no depth (dark, shiny, glass)
    kind: str = "matte"  # matte | dark | metal | glass | flat: what makes a part HARD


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


@dataclass
class Scene:
    style: str
    room: np.ndarray  # (Lx, Ly, Hc)
    pieces: list[Piece]
    parts: list[Part]
    materials: list[Material]
    atlas: tx.Atlas
    lights: np.ndarray  # (L, 3) point lights
    light_power: np.ndarray  # (L,)
    skin: int  # material index of the hand
    ambient: float = 0.3
    fill_dir: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))  # towards the fill light
    fill_power: float = 0.3


# --------------------------------------------------------------------------------------------
# style palettes: (front textures, carcass, counter, wall, floor, handle, hard kinds)


def _palette(style: str, rng: np.random.Generator, ab: tx.AtlasBuilder, mats: list[Material]):
    def mat(tex, **kw) -> int:
        mats.append(Material(ab.add(tex, wrap=not kw.get("fit", False)), **kw))
        return len(mats) - 1

    def jitter(c, a=18):
        return tuple(float(np.clip(x + rng.uniform(-a, a), 0, 255)) for x in c)

    p: dict[str, list[int] | int] = {}
    if style == "kitchen":
        woods = [(168, 118, 70), (135, 92, 55), (190, 150, 100)]
        p["front"] = [
            mat(
                tx.printed_label(
                    rng,
                    tx.wood(rng, jitter(w), jitter((w[0] * 0.6, w[1] * 0.6, w[2] * 0.55))),
                    n=int(rng.integers(0, 2)),
                ),
                fit=True,
            )
            for w in woods
        ]
        p["front"] += [
            mat(
                tx.printed_label(rng, tx.noise_paint(rng, jitter((232, 228, 215)), 10), n=1),
                fit=True,
            )
        ]
        p["carcass"] = mat(tx.noise_paint(rng, jitter((225, 220, 205)), 8), scale=0.6)
        p["counter"] = mat(tx.noise_paint(rng, jitter((90, 88, 85)), 45), scale=0.4, spec=0.2)
        p["wall"] = mat(tx.tiles(rng, jitter((228, 230, 226)), n_tiles=4), scale=0.6)
        p["wall2"] = mat(tx.noise_paint(rng, jitter((236, 226, 200)), 14), scale=1.5)
        p["floor"] = mat(tx.checker(rng, jitter((200, 195, 185)), jitter((120, 110, 100))), scale=1.2)
    elif style == "lab":
        p["front"] = [
            mat(
                tx.printed_label(rng, tx.noise_paint(rng, jitter(c), 12), n=int(rng.integers(1, 3))),
                fit=True,
            )
            for c in [(200, 205, 210), (120, 150, 185), (215, 210, 190)]
        ]
        p["front"] += [
            mat(tx.printed_label(rng, tx.brushed_metal(rng), n=1), fit=True, spec=0.35, shininess=60)
        ]
        p["carcass"] = mat(tx.noise_paint(rng, jitter((190, 192, 195)), 8), scale=0.6)
        p["counter"] = mat(tx.noise_paint(rng, jitter((45, 48, 50)), 14), scale=0.4, spec=0.25)
        p["wall"] = mat(tx.noise_paint(rng, jitter((220, 225, 228)), 12), scale=1.2)
        p["wall2"] = mat(tx.poster(rng), fit=True)
        p["floor"] = mat(tx.tiles(rng, jitter((170, 175, 170)), jitter((90, 95, 90)), n_tiles=3), scale=0.9)
    elif style == "office":
        p["front"] = [
            mat(
                tx.printed_label(rng, tx.wood(rng, jitter((180, 140, 95)), jitter((120, 85, 55))), n=1),
                fit=True,
            ),
            mat(tx.printed_label(rng, tx.noise_paint(rng, jitter((90, 100, 115)), 14), n=1), fit=True),
            mat(tx.printed_label(rng, tx.noise_paint(rng, jitter((235, 235, 230)), 10), n=2), fit=True),
        ]
        p["carcass"] = mat(tx.noise_paint(rng, jitter((210, 205, 195)), 10), scale=0.6)
        p["counter"] = mat(tx.wood(rng, jitter((175, 135, 90)), jitter((115, 80, 50))), scale=0.8)
        p["wall"] = mat(tx.noise_paint(rng, jitter((215, 220, 210)), 12), scale=1.2)
        p["wall2"] = mat(tx.poster(rng), fit=True)
        p["floor"] = mat(tx.fabric(rng, jitter((110, 105, 120))), scale=0.5)
    else:  # storage
        p["front"] = [
            mat(
                tx.printed_label(rng, tx.noise_paint(rng, jitter(c), 16), n=int(rng.integers(1, 3))),
                fit=True,
            )
            for c in [(70, 110, 150), (160, 160, 150), (150, 60, 50)]
        ]
        p["front"] += [
            mat(
                tx.printed_label(rng, tx.wood(rng, jitter((200, 170, 120)), jitter((140, 110, 70))), n=1),
                fit=True,
            )
        ]
        p["carcass"] = mat(tx.brushed_metal(rng, jitter((150, 152, 150))), scale=0.6, spec=0.15)
        p["counter"] = mat(tx.wood(rng, jitter((190, 160, 110)), jitter((130, 100, 60))), scale=0.8)
        p["wall"] = mat(tx.bricks(rng, jitter((150, 75, 60))), scale=1.2)
        p["wall2"] = mat(tx.noise_paint(rng, jitter((200, 200, 195)), 20), scale=1.5)
        p["floor"] = mat(tx.noise_paint(rng, jitter((140, 138, 132)), 30), scale=1.0)
    p["ceiling"] = mat(tx.noise_paint(rng, (240, 240, 238), 6), scale=2.0)
    p["handle"] = mat(tx.brushed_metal(rng, (185, 185, 190)), scale=0.1, spec=0.4, shininess=60)
    p["handle_dark"] = mat(tx.noise_paint(rng, (40, 40, 42), 8), scale=0.1, spec=0.2)
    p["box"] = [
        mat(tx.printed_label(rng, tx.noise_paint(rng, jitter(c, 25), 20), n=2), fit=True)
        for c in [(190, 150, 100), (200, 200, 195), (90, 120, 160)]
    ]
    p["bottle"] = [
        mat(tx.printed_label(rng, tx.noise_paint(rng, jitter(c, 30), 10), n=1, scale=1.4), fit=True, spec=0.3)
        for c in [(60, 120, 60), (170, 50, 40), (230, 230, 235)]
    ]
    p["poster"] = mat(tx.poster(rng), fit=True)
    # hard appearances: the paper's metal and glass cases, plus black lacquer and plain paint
    p["dark"] = mat(tx.flat(rng, (28, 28, 30)), fit=True, spec=0.5, shininess=80, dropout=0.75, kind="dark")
    p["metal"] = mat(
        tx.brushed_metal(rng, (200, 202, 205)), fit=True, spec=0.9, shininess=120, dropout=0.55, kind="metal"
    )
    p["glass"] = mat(
        tx.flat(rng, (70, 85, 90)), fit=True, spec=1.0, shininess=200, dropout=0.95, kind="glass"
    )
    p["plain"] = mat(tx.flat(rng, jitter((205, 205, 200))), fit=True, kind="flat")
    tone = [(224, 172, 140), (198, 140, 105), (150, 100, 72), (236, 192, 165)][int(rng.integers(4))]
    p["skin"] = mat(tx.skin(rng, tone), scale=0.08, spec=0.12, shininess=15)
    return p


# --------------------------------------------------------------------------------------------


class _Builder:
    def __init__(self, rng: np.random.Generator, style: str, hard: bool):
        self.rng = rng
        self.style = style
        self.hard = hard
        self.ab = tx.AtlasBuilder()
        self.mats: list[Material] = []
        self.pieces: list[Piece] = []
        self.parts: list[Part] = []
        self.pal = _palette(style, rng, self.ab, self.mats)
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


def _wall_frame(room, wall: str, offset: float, depth: float) -> np.ndarray:
    """T_wF of furniture whose back touches `wall` (n/e/s/w), `offset` m along it from its left end."""
    Lx, Ly, _ = room
    if wall == "n":  # back at y = Ly, faces -y
        y_F, o = np.array([0.0, 1.0, 0.0]), np.array([offset, Ly - depth, 0.0])
    elif wall == "s":
        y_F, o = np.array([0.0, -1.0, 0.0]), np.array([Lx - offset, depth, 0.0])
    elif wall == "e":
        y_F, o = np.array([1.0, 0.0, 0.0]), np.array([Lx - depth, Ly - offset, 0.0])
    else:
        y_F, o = np.array([-1.0, 0.0, 0.0]), np.array([depth, offset, 0.0])
    z = np.array([0.0, 0.0, 1.0])
    x_F = np.cross(y_F, z)
    return rt(np.stack([x_F, y_F, z], 1), o)


def _room(b: _Builder, room) -> None:
    Lx, Ly, Hc = room
    th = 0.1
    p = b.pal
    I = rt()
    b.add_box(I, [-th, -th, -th], [Lx + th, Ly + th, 0], p["floor"])
    b.add_box(I, [-th, -th, Hc], [Lx + th, Ly + th, Hc + th], p["ceiling"])
    walls = {
        "n": ([-th, Ly, 0], [Lx + th, Ly + th, Hc]),
        "s": ([-th, -th, 0], [Lx + th, 0, Hc]),
        "e": ([Lx, -th, 0], [Lx + th, Ly + th, Hc]),
        "w": ([-th, -th, 0], [0, Ly + th, Hc]),
    }
    for k, (lo, hi) in walls.items():
        b.add_box(I, lo, hi, p["wall"] if k in ("n", "e") else p["wall2"])
    # posters on the walls give the background some corners
    for wall in ("n", "e", "s", "w"):
        if b.rng.random() < 0.7:
            L = Lx if wall in ("n", "s") else Ly
            T = _wall_frame(room, wall, b.rng.uniform(0.3, L - 1.0), 0.0)
            w, h = b.rng.uniform(0.4, 0.8), b.rng.uniform(0.4, 0.7)
            z = b.rng.uniform(1.5, 1.9)
            b.add_box(T, [0, -0.005, z], [w, 0.0, z + h], p["poster"])


def _base_run(b: _Builder, T_wF, cells, D, H, counter=True, z0=0.0, wall_cabinet=False) -> float:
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


def _drawer_stack(n: int, lo=0.1, hi=1.0):
    h = (hi - lo) / n
    return [("drawer", lo + i * h, h) for i in range(n)]


def _hinged(rng) -> str:
    return "door_left" if rng.random() < 0.5 else "door_right"


def build_scene(style: str, seed: int, hard: bool = False) -> Scene:
    if style not in STYLES:
        raise ValueError(f"unknown scene style {style!r}; choose one of {', '.join(STYLES)}")
    rng = np.random.default_rng([seed, STYLES.index(style), int(hard)])
    b = _Builder(rng, style, hard)
    room = np.array([rng.uniform(4.2, 5.4), rng.uniform(3.8, 4.6), rng.uniform(2.5, 2.8)])
    _room(b, room)
    Lx, Ly, _ = room
    if style == "kitchen":
        D, H = 0.58, 0.86
        cells = [
            (rng.uniform(0.45, 0.6), _drawer_stack(int(rng.integers(2, 4)))),
            (rng.uniform(0.7, 0.9), [("door_pair", 0.1, 0.9)]),
            (0.6, [("flap_down", 0.12, 0.62), ("drawer", 0.74, 0.26)]),
            (rng.uniform(0.4, 0.6), [(_hinged(rng), 0.1, 0.9)]),
        ]
        off = rng.uniform(0.3, 0.6)
        T = _wall_frame(room, "n", off, D)
        run = _base_run(b, T, cells, D, H)
        # wall cabinets over the run
        Tw = _wall_frame(room, "n", off + 0.05, 0.34)
        wc = [(run / 3 - 0.03, [(_hinged(rng), 0.0, 1.0)]), (run / 3 - 0.03, [("door_pair", 0.0, 1.0)])]
        _base_run(b, Tw, wc, 0.34, 0.7, counter=False, z0=1.45, wall_cabinet=True)
        # fridge / pantry on the east wall
        Te = _wall_frame(room, "e", rng.uniform(0.4, 0.9), 0.62)
        _base_run(
            b,
            Te,
            [(0.62, [(_hinged(rng), 0.05, 0.6), (_hinged(rng), 0.66, 0.33)])],
            0.62,
            1.85,
            counter=False,
        )
    elif style == "lab":
        D, H = 0.62, 0.9
        cells = [
            (0.5, _drawer_stack(4)),
            (rng.uniform(0.8, 1.0), [("door_pair", 0.1, 0.9)]),
            (0.5, _drawer_stack(2)),
            (rng.uniform(0.5, 0.6), [(_hinged(rng), 0.1, 0.9)]),
        ]
        T = _wall_frame(room, "n", rng.uniform(0.3, 0.7), D)
        _base_run(b, T, cells, D, H)
        Te = _wall_frame(room, "e", rng.uniform(0.3, 0.8), 0.5)
        _base_run(
            b,
            Te,
            [
                (0.9, [("door_pair", 0.04, 0.95)]),
                (1.0, [("slide_pair", 0.55, 0.4), ("flap_down", 0.05, 0.45)]),
            ],
            0.5,
            1.9,
            counter=False,
        )
    elif style == "office":
        # desk with a drawer pedestal, a filing cabinet, a cupboard with sliding doors
        T = _wall_frame(room, "n", rng.uniform(0.3, 0.8), 0.7)
        ped = _base_run(b, T, [(0.45, _drawer_stack(3, 0.05, 0.98))], 0.6, 0.7, counter=False)
        dw = rng.uniform(1.2, 1.6)
        b.add_box(T, [0, 0, 0.72], [dw, 0.7, 0.75], b.pal["counter"])
        b.add_box(T, [dw - 0.05, 0.02, 0], [dw - 0.01, 0.68, 0.72], b.pal["carcass"])
        b.clutter_on(T, 0.05, dw - 0.1, 0.2, 0.65, 0.75, int(rng.integers(3, 6)))
        del ped
        Tf = _wall_frame(room, "n", rng.uniform(2.3, 2.6), 0.6)
        _base_run(
            b,
            Tf,
            [(0.5, _drawer_stack(4, 0.03, 0.98)), (rng.uniform(0.8, 1.0), [("door_pair", 0.06, 0.9)])],
            0.6,
            rng.uniform(0.8, 1.3),
            counter=True,
        )
        Te = _wall_frame(room, "e", rng.uniform(0.7, 1.0), 0.45)
        _base_run(
            b,
            Te,
            [(1.2, [("slide_pair", 0.05, 0.9)]), (0.5, [(_hinged(rng), 0.04, 0.95)])],
            0.45,
            1.9,
            counter=False,
        )
    else:  # storage: lockers, a chest with a lid, a wardrobe with sliding panels, shelving
        T = _wall_frame(room, "n", rng.uniform(0.3, 0.6), 0.5)
        n_lock = int(rng.integers(2, 4))
        _base_run(
            b,
            T,
            [(0.4, [("door_left" if i % 2 else "door_right", 0.05, 0.92)]) for i in range(n_lock)],
            0.5,
            1.8,
            counter=False,
        )
        # a chest with a lid along the same wall
        Tc = _wall_frame(room, "n", 0.6 + 0.4 * n_lock + rng.uniform(0.1, 0.4), 0.5)
        b.carcass(Tc, 0.8, 0.5, 0.5, shelf=False)
        b.add_box(Tc, [0, -0.01, 0], [0.8, 0.0, 0.5], int(rng.choice(b.pal["front"])))
        b.lid(Tc, 0.0, 0.8, 0.5, 0.5)
        Te = _wall_frame(room, "e", rng.uniform(0.3, 0.9), 0.6)
        _base_run(
            b,
            Te,
            [(1.3, [("slide_pair", 0.04, 0.95)]), (0.6, _drawer_stack(3, 0.05, 0.9))],
            0.6,
            1.0,
            counter=True,
        )
    # shelving with crates against the west wall (all styles): static clutter for the background
    Tw = _wall_frame(room, "w", rng.uniform(0.6, 1.4), 0.4)
    for level in (0.05, 0.5, 0.95, 1.4):
        b.add_box(Tw, [0, 0, level], [1.2, 0.4, level + 0.02], b.pal["counter"])
        b.clutter_on(Tw, 0.03, 1.15, 0.05, 0.35, level + 0.02, int(rng.integers(1, 4)))
    for x in (0.0, 1.18):
        b.add_box(Tw, [x, 0, 0], [x + 0.02, 0.4, 1.8], b.pal["carcass"])
    # a ceiling lamp (point light with falloff) and daylight from a window side (directional fill)
    lights = np.array([[Lx * rng.uniform(0.35, 0.65), Ly * rng.uniform(0.4, 0.6), room[2] - 0.05]])
    power = np.array([0.75]) * rng.uniform(0.9, 1.1)
    fill = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.6])
    fill /= np.linalg.norm(fill)
    return Scene(
        style,
        room,
        b.pieces,
        b.parts,
        b.mats,
        b.ab.build(),
        lights,
        power,
        b.pal["skin"],
        fill_dir=fill,
        fill_power=float(rng.uniform(0.25, 0.4)),
    )
