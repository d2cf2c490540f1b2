"""`artistream export RESULTS.json [--urdf OUT.urdf] [--json OUT.json]`: the estimated joints as a URDF
model a motion planner loads, and/or a scene-graph JSON (docs/formats.md#urdf-and-scene-graph-export).

View the URDF with `rerun OUT.urdf`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from streamer.errors import InputError


def add_arguments(p) -> None:
    p.add_argument("results", metavar="RESULTS.json", help="results JSON of `artistream run --results`")
    p.add_argument("--urdf", metavar="OUT.urdf", help="write the URDF model here")
    p.add_argument("--json", metavar="OUT.json", help="write the scene-graph JSON here")


def main(args) -> int:
    from streamer.export import build, scene_graph_json, to_urdf
    from streamer.formats import read_json
    from streamer.outputs import check_writable
    from streamer.results import write_text_atomic

    outputs = {"--urdf": args.urdf, "--json": args.json}
    if not any(outputs.values()):
        raise InputError("give --urdf OUT.urdf and/or --json OUT.json")
    for flag, path in outputs.items():
        if path and Path(path).resolve() == Path(args.results).resolve():
            raise InputError(f"{flag} {path}: is the results file itself")
        if path:
            check_writable(path, flag)
    results = read_json(Path(args.results))  # InputError naming the file when unreadable or not JSON
    try:
        model = build(results)
    except ValueError as e:
        raise InputError(f"{args.results}: {e}") from None
    if args.urdf:
        write_text_atomic(args.urdf, to_urdf(model))
    if args.json:
        write_text_atomic(args.json, scene_graph_json(model))

    written = " and ".join(p for p in (args.urdf, args.json) if p)
    if not model.joints:
        print(f"artistream export: {args.results} has no estimated joint; {written} holds the world link only",
              file=sys.stderr)
    else:
        kinds = ", ".join(f"{j.name} ({j.type})" for j in model.joints)
        left = f"; {len(model.left_out)} segment(s) left out (listed in the output)" if model.left_out else ""
        print(f"artistream export: {written}: {kinds}{left}", file=sys.stderr)
    return 0
