"""`artistream evaluate ROOT --out DIR`: run every sequence under ROOT, score it with the Arti4D protocol,
and write the report (`docs/evaluation.md`); `--compare A B` prints the difference of two such folders.

DIR/metrics.json    every figure of the report, and the settings it ran with
DIR/report.md       the tables (joints like the paper's Table 1, yield, failure causes, odometry)
DIR/sequences.csv   one row per interaction (and per spurious segment)
DIR/plots/          θ_err CDFs, per-scene bars, per sequence a timeline and the live estimates' convergence
DIR/runs/KEY.json   one sequence's record (its results file, rows, live estimates); KEY.tum its poses
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np

from streamer.cli import add_config_arguments
from streamer.errors import InputError
from streamer.outputs import check_writable
from streamer.results import write_json_atomic

log = logging.getLogger("artistream.evaluate")


def add_arguments(p) -> None:
    p.add_argument("root", metavar="ROOT", nargs="?", help="a folder of sequences (any depth)")
    p.add_argument("--out", default="out/evaluate", help="where the report and per-sequence records go")
    p.add_argument("--compare", nargs=2, metavar=("DIR_A", "DIR_B"),
                   help="print the per-metric difference between two evaluation folders (B − A)")
    p.add_argument("--changed", action="store_true", help="with --compare: only the figures that differ")
    p.add_argument("--workers", type=int, default=1, help="sequences run in parallel")
    p.add_argument("--engine", default="pool", help="pool (local processes, the default) | ray[:ADDRESS]")
    p.add_argument("--force", action="store_true", help="run every sequence again, even those already done")
    p.add_argument("--poses", default="gt", help="gt | droid | kiss-icp | open3d | PATH (as for run)")
    p.add_argument("--hands", choices=("auto", "oracle", "skin", "deeplab"))
    p.add_argument("--tracker", choices=("lk", "cotracker3"))
    add_config_arguments(p)


def find_sequences(root: Path) -> list[Path]:
    """Folders in the Arti4D raw layout (rgb/ and depth/) or the TUM layout (rgb.txt), sorted. Symbolic
    links are followed (an evaluation folder is often links to sequences stored elsewhere), each real
    folder once; a sequence's own subfolders are not searched."""
    found, seen = [], set()
    for top, dirs, files in os.walk(root, followlinks=True):
        real = os.path.realpath(top)
        if real in seen:  # a link back up the tree, or a second link to the same folder
            dirs[:] = []
            continue
        seen.add(real)
        if ("rgb" in dirs and "depth" in dirs) or "rgb.txt" in files:
            found.append(Path(top))
            dirs[:] = []
        dirs.sort()
    return sorted(found)


def _key(seq: Path, root: Path) -> str:
    """The sequence's path under ROOT: unique where two folders share a name."""
    rel = seq.relative_to(root).as_posix()
    return seq.name if rel == "." else rel


def _load_done(path: Path, settings: dict, force: bool) -> dict | None:
    from streamer.evaluation.task import RECORD_VERSION

    if force or not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # half-written or damaged: run it again
    if record.get("version") != RECORD_VERSION:
        return None
    if record.get("settings") != settings:
        raise InputError(f"{path}: made with other settings ({record.get('settings')}); "
                         "use --force to run again, or another --out")
    return record


def main(args) -> int:
    if args.compare:
        return _compare(*args.compare, changed_only=args.changed)
    if args.root is None:
        raise InputError("evaluate: give ROOT, or --compare DIR_A DIR_B")
    from streamer.commands.run import config_from_args
    from streamer.evaluation.engines import TaskFailed, parse_engine, run_tasks
    from streamer.evaluation.task import Job, Settings, evaluate_sequence
    from streamer.formats import write_tum

    config_from_args(args)  # validate before any work
    parse_engine(args.engine)
    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    root, out = Path(args.root), Path(args.out)
    check_writable(out, "--out", directory=True)
    seqs = find_sequences(root)
    if not seqs:
        raise InputError(f"{root}: no sequence found (expected rgb/ and depth/ folders, or rgb.txt)")
    # Paths absolute: a task may run in another working directory (a Ray worker on another node).
    poses = str(Path(args.poses).resolve()) if Path(args.poses).is_file() else args.poses
    configs = tuple(str(Path(c).resolve()) if Path(c).exists() else c for c in args.config)  # or shipped names
    settings = Settings(poses, args.hands, args.tracker, configs, tuple(args.overrides))
    runs = out / "runs"
    jobs = [Job(str(s.resolve()), _key(s, root), s.parent.name, settings) for s in seqs]
    records, todo = {}, []
    for job in jobs:
        done = _load_done(runs / f"{job.key}.json", settings.as_dict(), args.force)
        if done is None:
            todo.append(job)
        else:
            records[job.key] = done
    if records:
        log.info("%d of %d sequences already evaluated in %s (kept; --force runs them again)",
                 len(records), len(jobs), runs)
    broken = {}
    for i, record in run_tasks(evaluate_sequence, todo, engine=args.engine, workers=args.workers,
                               progress=not args.quiet):
        key = todo[i].key
        if isinstance(record, TaskFailed):
            log.error("%s: could not be evaluated: %s", key, record.message)
            broken[key] = record.message
            continue
        if record["trajectory"] is not None:
            tr = record["trajectory"]
            (runs / key).parent.mkdir(parents=True, exist_ok=True)
            write_tum(runs / f"{key}.tum", np.asarray(tr["timestamps"]), np.asarray(tr["T_wc"], float),
                      np.asarray(tr["maps"]))
        write_json_atomic(runs / f"{key}.json", record)
        records[key] = record
    ordered = [records[j.key] for j in jobs if j.key in records]
    summary = write_report(out, ordered, settings.as_dict(), root, broken)
    from streamer.evaluation.report import format_summary

    print(format_summary(summary))
    print(f"report: {out / 'report.md'}")
    if broken:
        print(f"artistream evaluate: {len(broken)} of {len(jobs)} sequences could not be evaluated: "
              + ", ".join(broken), flush=True)
        return 1
    return 0


def write_report(out: Path, records: list[dict], settings: dict, root: Path, broken: dict[str, str]) -> dict:
    """metrics.json, sequences.csv, report.md and the plots, from the sequences' records."""
    from streamer.evaluation import plots
    from streamer.evaluation.protocol import Interaction
    from streamer.evaluation.report import odometry_summary, report_markdown, summarize, write_csv

    rows_of = {r["key"]: [Interaction.from_dict(d) for d in r["rows"]] for r in records}
    rows = [row for r in records for row in rows_of[r["key"]]]
    summary = summarize(rows)
    summary.update({"root": str(root), "settings": settings, "sequences": [r["key"] for r in records],
                    "broken": broken})
    odometry = {r["key"]: r["odometry"] for r in records if r.get("odometry")}
    if odometry:
        summary["odometry"] = odometry
        summary["odometry_summary"] = odometry_summary(odometry)
        presets = {r["key"]: r.get("preset") for r in records}
        for preset in sorted({p for p in presets.values() if p}):
            summary["odometry_summary"][preset] = odometry_summary(
                {k: o for k, o in odometry.items() if presets[k] == preset})
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "sequences.csv", rows)
    figs = out / "plots"
    (figs / "sequences").mkdir(parents=True, exist_ok=True)
    made = [plots.theta_cdf(rows, figs / "theta_err_cdf.png"), plots.scene_bars(summary, figs / "scenes.png")]
    for r in records:
        plots.sequence_plot(r, rows_of[r["key"]], figs / "sequences" / f"{r['key'].replace('/', '__')}.png")
    write_json_atomic(out / "metrics.json", summary)
    rel = [str(p.relative_to(out)) for p in made]
    (out / "report.md").write_text(report_markdown(summary, settings, broken, rel))
    return summary


def _compare(a: str, b: str, changed_only: bool) -> int:
    from streamer.evaluation.report import compare, format_compare

    loaded = []
    for d in (a, b):
        path = Path(d) / "metrics.json"
        try:
            loaded.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as e:
            raise InputError(f"{path}: cannot read ({e})") from None
    print(format_compare(compare(*loaded), a, b, changed_only))
    return 0
