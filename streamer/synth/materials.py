"""Materials of the generated rooms: `Material` (how a surface looks to the camera and to the depth sensor)
and each style's palette, the textures its furniture, walls, clutter and hand are drawn from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import textures as tx


@dataclass
class Material:
    tex: int
    fit: bool = False  # texture stretched once over each face (print, posters) vs tiled
    scale: float = 0.5  # m per texture tile when tiled
    spec: float = 0.0  # Blinn-Phong specular weight (metal, glass, lacquer)
    shininess: float = 40.0
    dropout: float = 0.0  # fraction of pixels where the ToF sensor returns no depth (dark, shiny, glass)
    kind: str = "matte"  # matte | dark | metal | glass | flat: what makes a part HARD


def palette(style: str, rng: np.random.Generator, ab: tx.AtlasBuilder, mats: list[Material]):
    """The style's materials, appended to `mats` (their textures to `ab`): name → material index, or a
    list of indices to choose from (front textures, carcass, counter, walls, floor, handles, clutter,
    the hard appearances and the hand's skin)."""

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
