"""`artistream bench`: the speed, latency and memory figures, measured in one run on this machine, written as
JSON; `--table` prints the README's table from such a JSON. Four tools measure one part alone:
`artistream bench frontend time|eval SEQ...`, `artistream bench synth`, `artistream bench models` (the
learned models' time per call) and `artistream bench fit-poses` (the pose-level back-end). The code is in
`streamer.bench`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

TOOLS = ("frontend", "synth", "models", "fit-poses")


def _options(p) -> None:
    p.add_argument("--quick", action="store_true", help="skip the 3000-frame memory run (figures null)")
    p.add_argument("--out", default="out/bench.json", help="JSON figures go here")
    p.add_argument("--data", default="out/bench-data", help="where the generated sequences are kept")
    p.add_argument("--frames", type=int, default=450, help="length of the generated sequence")
    p.add_argument("--preset", choices=("easy", "hard"), default="easy",
                   help="the generated sequence's preset (hard: motion blur, noise, faster camera)")
    p.add_argument("--table", nargs="?", const="", default=None, metavar="JSON",
                   help="print the README's Measured table from a bench JSON (default: --out) and exit; "
                        "runs nothing")
    p.add_argument("--config", action="append", default=[], metavar="FILE", help="YAML overlay (repeatable)")


def add_arguments(p) -> None:
    _options(p)
    # Everything from the first positional on: `key=value` overrides, or a tool and its own arguments
    # (options included, which a plain list of positionals would leave to the top-level parser).
    p.add_argument("overrides", nargs=argparse.REMAINDER, metavar="key=value | TOOL ...",
                   help="config overrides (hands.window=12), or a tool with its own --help: "
                        "`frontend time|eval SEQ...` (the front-end alone on given sequences), "
                        "`synth` (the generator's throughput), `models` (the learned models' time per call), "
                        "`fit-poses` (the pose-level back-end on generated problems)")


def _frontend(argv: list[str], args) -> int:
    from streamer.bench.frontend import bench_frontend, eval_frontend, summarize_frontend
    from streamer.config import load_config, to_dict
    from streamer.sources.arti4d import Arti4DSequence

    ap = argparse.ArgumentParser(
        prog="artistream bench frontend",
        description="time: per-stage ms per frame on SEQ (or a short generated sequence); eval: score the "
                    "tracks against each generated SEQ's ground truth. Prints JSON.")
    ap.add_argument("mode", choices=("time", "eval"))
    ap.add_argument("args", nargs="*", metavar="SEQ|key=value",
                    help="sequence directories, and config overrides (tracking.lk_anchor_radius=10)")
    ap.add_argument("--hands", default="oracle", choices=("oracle", "skin", "auto", "deeplab"),
                    help="hand masks: the sequence's ground truth (oracle, the default) or a detector")
    ap.add_argument("--config", action="append", default=[], metavar="FILE", help="YAML overlay (repeatable)")
    ap.add_argument("--repeats", type=int, default=1, help="time: per frame, the minimum over this many runs")
    ap.add_argument("--max-frames", type=int, default=None, help="time: the first N frames only")
    a = ap.parse_intermixed_args(argv)  # options may sit between the mode and the sequences
    seqs = [x for x in a.args if "=" not in x]
    cfg = load_config([*args.config, *a.config], [x for x in a.args if "=" in x])
    if a.mode == "eval":
        runs = [eval_frontend(s, a.hands, cfg) for s in seqs]
        summary = summarize_frontend(runs) if runs else None
        for r in runs:
            for g in r["segments"]:
                del g["errors_px"]
        print(json.dumps({"config": to_dict(cfg), "summary": summary, "runs": runs}))
    else:
        src = Arti4DSequence(seqs[0]) if seqs else None
        print(json.dumps(bench_frontend(src, cfg, hands=a.hands, max_frames=a.max_frames, repeats=a.repeats),
                         indent=1))
    return 0


def _models(argv: list[str], args) -> int:
    from streamer.bench.models import MODELS, bench_models
    from streamer.config import load_config

    ap = argparse.ArgumentParser(prog="artistream bench models",
                                 description="the learned models' time per call at the paper's input sizes, "
                                             "random weights, on models.device. Prints JSON.")
    ap.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides (models.device=cuda)")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per model (after one warm-up)")
    ap.add_argument("--only", default=",".join(MODELS), help=f"comma-separated subset of {', '.join(MODELS)}")
    a = ap.parse_args(argv)
    names = [n for n in a.only.split(",") if n]
    if unknown := [n for n in names if n not in MODELS]:
        ap.error(f"--only: unknown {', '.join(unknown)} (one of {', '.join(MODELS)})")
    from estimator.device import DeviceUnavailable
    from streamer.errors import InputError

    cfg = load_config(args.config, a.overrides)
    try:
        figures = bench_models(cfg.models.device, a.repeats, names)
    except DeviceUnavailable as e:
        raise InputError(str(e)) from None
    print(json.dumps(figures, indent=1))
    return 0


def _fit_poses(argv: list[str], args) -> int:
    from streamer.bench.poses import bench_fit_poses, make_problems, save_problems
    from streamer.config import load_config

    ap = argparse.ArgumentParser(prog="artistream bench fit-poses",
                                 description="fit_poses on generated part-pose problems (10-60 poses, 2°/5 mm "
                                             "noise): time per problem and accuracy. Prints JSON.")
    ap.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides (graph.huber_k=2)")
    ap.add_argument("--problems", type=int, default=120, help="how many problems")
    ap.add_argument("--seed", type=int, default=0, help="the generator's seed")
    ap.add_argument("--save", metavar="NPZ", help="also write the problems here, for another estimator")
    a = ap.parse_args(argv)
    cfg = load_config(args.config, a.overrides)
    if a.save:
        save_problems(a.save, make_problems(a.problems, a.seed))
    print(json.dumps(bench_fit_poses(a.problems, a.seed, cfg.graph), indent=1))
    return 0


def _table(path: str) -> int:
    from streamer.bench.report import readme_table
    from streamer.errors import InputError

    try:
        fig = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"--table {path}: not a bench JSON ({e})") from None
    print(readme_table(fig, path))
    return 0


def main(args) -> int:
    rest = list(args.overrides)
    if rest and rest[0] == "frontend":
        return _frontend(rest[1:], args)
    if rest and rest[0] == "models":
        return _models(rest[1:], args)
    if rest and rest[0] == "fit-poses":
        return _fit_poses(rest[1:], args)
    if rest and rest[0] == "synth":
        from streamer.bench.synth import main as synth_main

        synth_main(rest[1:], prog="artistream bench synth")
        return 0
    if any(t.startswith("-") for t in rest):  # `bench key=value --quick`: the option went with the overrides
        p = argparse.ArgumentParser(prog="artistream bench")
        _options(p)
        _, rest = p.parse_known_args(rest, namespace=args)  # sets only the options given again
        unknown = [t for t in rest if t.startswith("-") or "=" not in t]
        if unknown:
            p.error(f"unrecognized arguments: {' '.join(unknown)}")
    args.overrides = rest
    if args.table is not None:
        return _table(args.table or args.out)

    from streamer.bench import run_bench
    from streamer.bench.report import summary
    from streamer.commands.run import config_from_args
    from streamer.outputs import check_writable

    cfg = config_from_args(args)
    check_writable(args.out, "--out")
    say = (lambda *a: None) if args.quiet else (lambda *a: print("bench:", *a, flush=True))
    fig = run_bench(cfg, Path(args.data), frames=args.frames, preset=args.preset, quick=args.quick,
                    config_files=args.config, overrides=args.overrides, say=say, progress=not args.quiet)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(fig, indent=2, default=float))
    for line in summary(fig, args.out):
        print(line)
    return 0
