"""Procedural rooms: furniture carrying articulated parts (doors, flaps, drawers, sliding panels,
lids) with handles, static clutter, and four styles (kitchen, lab, office, storage) that differ in
layout and materials.

World frame: z up, floor at z = 0, the room spans [0, Lx] × [0, Ly]. Furniture (`furniture`, built in
its own frame) is placed against a wall; its materials come from the style's palette (`materials`).
This module lays out each style's room.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import textures as tx
from .furniture import Builder, Part, base_run
from .geometry import Piece, rt
from .materials import Material

STYLES = ("kitchen", "lab", "office", "storage")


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


def _room(b: Builder, room) -> None:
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


def _drawer_stack(n: int, lo=0.1, hi=1.0):
    h = (hi - lo) / n
    return [("drawer", lo + i * h, h) for i in range(n)]


def _hinged(rng) -> str:
    return "door_left" if rng.random() < 0.5 else "door_right"


def build_scene(style: str, seed: int, hard: bool = False) -> Scene:
    if style not in STYLES:
        raise ValueError(f"unknown scene style {style!r}; choose one of {', '.join(STYLES)}")
    rng = np.random.default_rng([seed, STYLES.index(style), int(hard)])
    b = Builder(rng, style, hard)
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
        run = base_run(b, T, cells, D, H)
        # wall cabinets over the run
        Tw = _wall_frame(room, "n", off + 0.05, 0.34)
        wc = [(run / 3 - 0.03, [(_hinged(rng), 0.0, 1.0)]), (run / 3 - 0.03, [("door_pair", 0.0, 1.0)])]
        base_run(b, Tw, wc, 0.34, 0.7, counter=False, z0=1.45, wall_cabinet=True)
        # fridge / pantry on the east wall
        Te = _wall_frame(room, "e", rng.uniform(0.4, 0.9), 0.62)
        base_run(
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
        base_run(b, T, cells, D, H)
        Te = _wall_frame(room, "e", rng.uniform(0.3, 0.8), 0.5)
        base_run(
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
        ped = base_run(b, T, [(0.45, _drawer_stack(3, 0.05, 0.98))], 0.6, 0.7, counter=False)
        dw = rng.uniform(1.2, 1.6)
        b.add_box(T, [0, 0, 0.72], [dw, 0.7, 0.75], b.pal["counter"])
        b.add_box(T, [dw - 0.05, 0.02, 0], [dw - 0.01, 0.68, 0.72], b.pal["carcass"])
        b.clutter_on(T, 0.05, dw - 0.1, 0.2, 0.65, 0.75, int(rng.integers(3, 6)))
        del ped
        Tf = _wall_frame(room, "n", rng.uniform(2.3, 2.6), 0.6)
        base_run(
            b,
            Tf,
            [(0.5, _drawer_stack(4, 0.03, 0.98)), (rng.uniform(0.8, 1.0), [("door_pair", 0.06, 0.9)])],
            0.6,
            rng.uniform(0.8, 1.3),
            counter=True,
        )
        Te = _wall_frame(room, "e", rng.uniform(0.7, 1.0), 0.45)
        base_run(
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
        base_run(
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
        base_run(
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
