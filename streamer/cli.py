"""`artistream` command line. Each command lives in `streamer/commands/<name>.py` and
exposes `add_arguments(parser)` and `main(args) -> int`; imports are lazy so `--help` is instant."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import threading

COMMANDS = {
    "demo": "generate a synthetic sequence, run the estimator on it, save a .rrd, print the errors",
    "synth": "write a synthetic sequence in the Arti4D raw layout with ground truth, or the evaluation suite",
    "run": "the streaming estimator on one sequence",
    "info": "what a sequence folder or ROS bag holds: topics and their roles, frames, poses, ground truth",
    "odometry": "estimated camera trajectory (TUM format); ATE when ground truth exists",
    "fit-poses": "the articulation back-end alone on a pose trajectory; prints a JSON joint",
    "export": "the estimated joints of a results JSON as a URDF model and/or a scene-graph JSON, for planners",
    "evaluate": "score every sequence under ROOT (Arti4D protocol): report, failure causes, CSV, plots",
    "bench": "throughput, latency, memory and incremental-vs-batch figures",
    "doctor": "what this installation can run: optional packages, the configured checkpoints, the device",
}


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so that a run ends as after Ctrl-C: the results so far
    written, child processes stopped."""

    status = 128 + signal.SIGTERM


def _terminated(signum, frame) -> None:
    raise Terminated


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="artistream",
        description="Online articulated-object estimation from a moving RGB-D camera (ArtiPoint, streamed).",
    )
    parser.add_argument("--quiet", "-q", action="store_true", help="no progress bar, warnings only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--quiet", "-q", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        module = importlib.import_module(f"streamer.commands.{name.replace('-', '_')}")
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    """`--config FILE` overlays and trailing dotted `key=value` overrides, for every command."""
    p.add_argument("--config", action="append", default=[], metavar="FILE", help="YAML overlay (repeatable)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. hands.window=12")


def main(argv: list[str] | None = None) -> int:
    from estimator.hands import HandModelUnavailable  # light, as is the next
    from estimator.masks_sam import SamUnavailable
    from estimator.tracking.cotracker import CoTrackerUnavailable  # light: torch is imported lazily
    from streamer.allocator import keep_freed_memory
    from streamer.config import ConfigError
    from streamer.errors import InputError, interruption

    os.environ.setdefault("RERUN_ANALYTICS", "0")
    keep_freed_memory()  # frame-sized buffers reused, not faulted in anew every frame
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    # `key=value` overrides may follow options too (`run SEQ --poses gt hands.window=12`), as Hydra users type them.
    unknown = [a for a in extra if a.startswith("-") or "=" not in a]
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    args.overrides = [*getattr(args, "overrides", []), *extra]
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    on_main = threading.current_thread() is threading.main_thread()  # only there can a handler be set
    previous = signal.signal(signal.SIGTERM, _terminated) if on_main else None
    try:
        return int(args._module.main(args) or 0)
    except (ConfigError, InputError, CoTrackerUnavailable, HandModelUnavailable, SamUnavailable) as e:
        print(f"artistream {args.command}: error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ImportError) as caught:
        e = interruption(caught)
        if e is None:
            raise
        stopped = "terminated" if isinstance(e, Terminated) else "interrupted"
        print(f"artistream {args.command}: {stopped}", file=sys.stderr)
        return getattr(e, "status", 128 + signal.SIGINT)
    finally:
        if on_main:
            signal.signal(signal.SIGTERM, previous or signal.SIG_DFL)


def console() -> None:
    """The `artistream` executable. After Ctrl-C or SIGTERM, once the command has written what it had
    and stopped its children, the process ends at once with 128 + the signal's number: the
    interpreter's teardown would run native libraries' exit-time checks on a state the signal cut
    short (Open3D's memory statistics exit with 1 when tensors of an interrupted import are left)."""
    status = main()
    if status in (128 + signal.SIGINT, 128 + signal.SIGTERM):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)


if __name__ == "__main__":
    console()
