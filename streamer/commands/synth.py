"""`artistream synth OUT`: write a synthetic RGB-D articulation sequence in the Arti4D raw layout
(SPEC §5) with ground truth; `--preview DIR` also saves small RGB / depth / hand-mask PNGs of a frame
in which the hand operates a part (the README's images)."""

from __future__ import annotations

import argparse
from pathlib import Path


def image_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must be WxH, e.g. 640x480, not {text!r}") from None
    if w < 32 or h < 24 or w > 4096 or h > 4096:
        raise argparse.ArgumentTypeError(f"--size {text}: width 32..4096, height 24..4096")
    return w, h


def _positive(text: str) -> int:
    v = int(text)
    if v < 2:
        raise argparse.ArgumentTypeError("must be at least 2")
    return v


def add_arguments(p) -> None:
    from streamer.synth import PRESETS, STYLES

    p.add_argument(
        "out", type=Path, metavar="OUT", help="sequence directory to write (its name is the sequence name)"
    )
    p.add_argument("--scene", choices=STYLES, default="kitchen", help="room style (default: kitchen)")
    p.add_argument(
        "--preset",
        choices=PRESETS,
        default="easy",
        help="easy, or hard: missing depth on dark/metal/glass parts, hand left in view, repeated "
        "interactions, faster motion with blur (default: easy)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed; the output is a function of all options")
    p.add_argument(
        "--frames", type=_positive, default=600, help="number of frames (default: 600, 40 s at 15 fps)"
    )
    p.add_argument(
        "--size", type=image_size, default=(640, 480), metavar="WxH", help="image size (default: 640x480)"
    )
    p.add_argument("--fps", type=float, default=15.0, help="frame rate (default: 15)")
    p.add_argument(
        "--preview",
        type=Path,
        default=None,
        metavar="DIR",
        help="also write synth_rgb.png, synth_depth.png, synth_hand_mask.png of an interaction frame",
    )


def main(args) -> int:
    from streamer.errors import InputError
    from streamer.synth import generate
    from streamer.synth.preview import write_preview

    if not (1.0 <= args.fps <= 120.0):
        raise InputError(f"--fps {args.fps}: must be within 1..120")
    out = generate(
        args.out,
        scene=args.scene,
        preset=args.preset,
        seed=args.seed,
        frames=args.frames,
        size=args.size,
        fps=args.fps,
        progress=not args.quiet,
    )
    if args.preview is not None:
        paths = write_preview(out, args.preview)
        if not args.quiet:
            print("preview: " + ", ".join(str(p) for p in paths))
    if not args.quiet:
        print(
            f"wrote {out} ({args.frames} frames, {args.size[0]}x{args.size[1]}, scene {args.scene}, "
            f"preset {args.preset}, seed {args.seed})"
        )
    return 0
