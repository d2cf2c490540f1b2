"""`artistream synth OUT`: write a synthetic RGB-D articulation sequence in the Arti4D raw layout
(docs/formats.md) with ground truth; `--preview DIR` also saves small RGB / depth / hand-mask PNGs of a frame
in which the hand operates a part (the documentation's images)."""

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


def _positive_or_one(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return v


def add_arguments(p) -> None:
    from streamer.synth import PRESETS, STYLES

    p.add_argument(
        "out", type=Path, metavar="OUT", nargs="?",
        help="sequence directory to write (its name is the sequence name)",
    )
    p.add_argument(
        "--suite", type=Path, metavar="DIR", default=None,
        help="write the evaluation suite instead: every scene x preset x seeds 100-102 "
        "(DIR/SCENE/SCENE_PRESET_SEED; sequences already there with the same options are kept)",
    )
    p.add_argument("--seeds", type=_positive_or_one, default=None, metavar="K",
                   help="with --suite: only the first K seeds of each scene and preset (a reduced suite)")
    p.add_argument("--workers", type=_positive_or_one, default=1, help="with --suite: sequences written in parallel")
    p.add_argument("--scene", choices=STYLES, default=None, help="room style (default: kitchen)")
    p.add_argument(
        "--preset",
        choices=PRESETS,
        default=None,
        help="easy, or hard: missing depth on dark/metal/glass parts, hand left in view, repeated "
        "interactions, faster motion with blur (default: easy)",
    )
    p.add_argument("--seed", type=int, default=None,
                   help="random seed (default: 0); the output is a function of all options")
    p.add_argument(
        "--frames", type=_positive, default=600, help="number of frames (default: 600, 40 s at 15 fps)"
    )
    p.add_argument(
        "--size", type=image_size, default=(640, 480), metavar="WxH", help="image size (default: 640x480)"
    )
    p.add_argument("--fps", type=float, default=None, help="frame rate (default: 15)")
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

    if args.suite is not None:
        return _suite(args)
    if args.out is None:
        raise InputError("synth: give OUT (one sequence) or --suite DIR")
    if args.seeds is not None or args.workers != 1:
        raise InputError("synth: --seeds and --workers apply to --suite only")
    scene, preset = args.scene or "kitchen", args.preset or "easy"
    seed, fps = 0 if args.seed is None else args.seed, 15.0 if args.fps is None else args.fps
    if not (1.0 <= fps <= 120.0):
        raise InputError(f"--fps {fps}: must be within 1..120")
    out = generate(
        args.out,
        scene=scene,
        preset=preset,
        seed=seed,
        frames=args.frames,
        size=args.size,
        fps=fps,
        progress=not args.quiet,
    )
    if args.preview is not None:
        paths = write_preview(out, args.preview)
        if not args.quiet:
            print("preview: " + ", ".join(str(p) for p in paths))
    if not args.quiet:
        print(
            f"wrote {out} ({args.frames} frames, {args.size[0]}x{args.size[1]}, scene {scene}, "
            f"preset {preset}, seed {seed})"
        )
    return 0


def _suite(args) -> int:
    from streamer.errors import InputError
    from streamer.synth.suite import write_suite

    if args.out is not None:
        raise InputError("synth: give either OUT or --suite DIR, not both")
    if any(v is not None for v in (args.scene, args.preset, args.seed, args.fps, args.preview)):
        raise InputError("synth --suite: the suite fixes scene, preset, seed and fps; only --size, --frames, "
                         "--seeds and --workers apply")
    paths = write_suite(args.suite, frames=args.frames, size=args.size, seeds=args.seeds,
                        workers=args.workers, progress=not args.quiet)
    if not args.quiet:
        print(f"wrote the suite: {len(paths)} sequences under {args.suite} ({args.frames} frames, "
              f"{args.size[0]}x{args.size[1]}); evaluate it with: artistream evaluate {args.suite} --out DIR")
    return 0
