"""`artistream run SEQ`: the streaming estimator on one sequence.

source → playback → pose provider → estimator step → sink, one frame at a time (`streamer.runner`);
results JSON at the end (also after Ctrl-C or SIGTERM, with the segments finished so far)."""

from __future__ import annotations

import argparse

from streamer.cli import add_config_arguments
from streamer.config import load_config
from streamer.runner import Runner, RunOutput
from streamer.sources import add_bag_arguments

__all__ = ["RunOutput", "Runner", "add_arguments", "config_from_args", "main", "run_sequence"]


def _at_least(low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    return parse


def add_arguments(p) -> None:
    p.add_argument("seq", metavar="SEQ", help="sequence directory (Arti4D raw layout or TUM RGB-D), ROS 1 .bag "
                   "file or ROS 2 bag folder")
    p.add_argument("--poses", default="gt", help="gt | droid | kiss-icp | open3d | PATH to a trajectory file "
                   "(TUM, Arti4D odom CSV, DROID-SLAM cam_trajectory.csv)")
    p.add_argument("--hands", choices=("auto", "oracle", "skin", "deeplab"),
                   help="hand detector (config hands.detector)")
    p.add_argument("--tracker", choices=("lk", "cotracker3"), help="point tracker (config tracking.backend)")
    p.add_argument("--playback", default="fast", help="fast | realtime[:SPEED]")
    p.add_argument("--rerun", default="none", help="none | spawn | save:PATH | connect[:ADDR] | serve[:PORT]")
    p.add_argument("--results", metavar="PATH", help="write the results JSON here")
    p.add_argument("--start", type=_at_least(0), default=0, help="first frame")
    p.add_argument("--frames", type=_at_least(1), default=None, help="process at most N frames")
    p.add_argument("--strict", action="store_true", help="a corrupt or missing frame is fatal")
    p.add_argument("--record-exclusion", metavar="PATH.npz", help="save the mask of pixels each frame's "
                   "odometry was told to ignore (hand, moving part), for `odometry --exclude PATH.npz`")
    add_bag_arguments(p)
    add_config_arguments(p)


def config_from_args(args):
    """Flags that are config keys become overrides, so they are validated the same way."""
    flags = {"hands.detector": getattr(args, "hands", None), "tracking.backend": getattr(args, "tracker", None)}
    extra = [f"{k}={v}" for k, v in flags.items() if v]
    return load_config(args.config, [*extra, *args.overrides])


def run_sequence(args, cfg=None, sink=None) -> RunOutput:
    """Run the estimator on `args.seq`; returns the results (and writes them when asked)."""
    cfg = cfg or config_from_args(args)  # validated before any data is read
    return Runner.from_args(args, cfg, sink).run()


def main(args) -> int:
    results = run_sequence(args).results
    n_ok = sum(a["status"] == "ok" for a in results["articulations"])
    print(f"{results['sequence']}: {results['frames']} frames at {results['timing']['fps']:.1f} fps, "
          f"{len(results['articulations'])} segments ({n_ok} estimated), {results['skipped_frames']} skipped, "
          f"{results['dropped_frames']} dropped" + (f"; results: {args.results}" if args.results else ""))
    return 0
