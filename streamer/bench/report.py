"""The bench's figures for people: the summary `artistream bench` prints after a run, and the README's
"Measured" table (`artistream bench --table JSON`), both read from the JSON alone."""

from __future__ import annotations

from pathlib import Path


def summary(fig: dict, out: str | Path) -> list[str]:
    """The lines printed at the end of a run; `out` is where the JSON went."""
    rt = fig["realtime_factor"]
    fe = fig["frontend"]["per_stage_ms"]["frontend"]
    pose = fig.get("pose_stage_ms") or {}
    lines = [
        f"real-time factor: gt {rt['gt']:.2f}, gt+rerun {rt['gt_rerun']:.2f} (targets 2, 1.3); "
        f"realtime playback dropped {fig['realtime_dropped_frames']} frames",
        "per pose provider, real-time factor and pose stage median/p95: " + ", ".join(
            f"{k} {rt[k]:.2f} ({pose[k]['median']:.1f}/{pose[k]['p95']:.1f} ms)" for k in PROVIDERS if k in pose),
        f"front-end per frame in interactions, 300 tracks: median {fe['median']:.1f} ms, p95 {fe['p95']:.1f} ms "
        f"(target: median 15 ms; each frame's fastest of {fig['frontend']['repeats']} runs)",
        f"decode+associate {fig['decode']['fps']:.0f} frames/s; first estimate after "
        f"{fig['first_estimate_frames']} frames; close latency {fig['close_latency_s']} s",
        "back-end incremental/batch ratio: " + ", ".join(f"{k}: {v['ratio']:.1f}x" for k, v in fig["backend"].items()
                                                         if isinstance(v, dict) and "ratio" in v),
    ]
    if fig["peak_rss_mb"] is not None:
        lines.append(f"peak RSS {fig['peak_rss_mb']:.0f} MB, growth 1000→3000 frames {fig['rss_growth_mb']:.1f} MB")
    lines.append(f"figures: {out}")
    return lines


PROVIDERS = ("gt", "file", "kiss_icp", "open3d")  # the JSON's keys, in the order printed
NAMES = {"file": "TUM file", "kiss_icp": "KISS-ICP", "open3d": "Open3D"}
TARGETS = {"file": "≥ 2", "kiss_icp": "≥ 1.5", "open3d": "≥ 1.3"}
NONE = "–"  # a figure the JSON does not hold (e.g. the memory run under --quick)


def _num(value, fmt: str, unit: str = "") -> str:
    return NONE + unit if value is None else f"{value:{fmt}}{unit}"


def _frames(values: list[int] | None) -> str:
    """First-estimate latency over the segments: one value, or the range when there are several."""
    if not values:
        return f"{NONE} frames"
    lo, hi = min(values), max(values)
    return f"{lo} frames" if lo == hi else f"{lo}–{hi} frames"


def table_rows(fig: dict) -> list[tuple[str, str, str]]:
    """(figure, measured, target) for each row of the README's table, in its order and wording."""
    rt = fig.get("realtime_factor") or {}
    upd = (fig.get("backend") or {}).get("update_ms") or {}
    isam = _num(upd.get("median"), ".1f", " ms")
    if upd.get("cpu_median") is not None:
        isam += f" (CPU {upd['cpu_median']:.1f} ms)"
    pose = fig.get("pose_stage_ms") or {}
    odometry = [k for k in PROVIDERS[1:] if k in rt]
    return [
        ("real-time factor: ground-truth poses, no viewer / saving a recording",
         " / ".join(_num(rt.get(k), ".2f") for k in ("gt", "gt_rerun")), "≥ 2 / ≥ 1.3"),
        ("real-time factor, other poses: " + " / ".join(NAMES[k] for k in odometry),
         " / ".join(_num(rt.get(k), ".2f") for k in odometry), " / ".join(TARGETS[k] for k in odometry)),
        ("pose stage per frame, median (p95): " + " / ".join(NAMES[k] for k in odometry),
         " / ".join(f"{_num((pose.get(k) or {}).get('median'), '.1f')} ({_num((pose.get(k) or {}).get('p95'), '.1f')})"
                    for k in odometry) + " ms", "open3d ≤ 35 ms median"),
        ("latency: first estimate after a segment opens / final result after it closes",
         f"{_frames(fig.get('first_estimate_frames'))} / {_num(fig.get('close_latency_s'), '.3f', ' s')}",
         "≤ 15 frames / ≤ 0.25 s"),
        ("iSAM2 update, 60 points, median", isam, "≤ 5 ms"),
        ("peak RSS over 3000 frames / growth from frame 1000 to 3000",
         f"{_num(fig.get('peak_rss_mb'), '.0f', ' MB')} / {_num(fig.get('rss_growth_mb'), '.1f', ' MB')}",
         "≤ 1.5 GB / ≤ 100 MB"),
    ]


def readme_table(fig: dict, path: str | Path = "out/bench.json") -> str:
    """The README's "Measured" block, from its generating comment to the table's last row, for the bench
    JSON `fig` read from `path`."""
    frames, name = fig.get("frames"), Path(fig.get("sequence") or "?").name
    size = (fig.get("frontend") or {}).get("size")
    cpus = (fig.get("machine") or {}).get("cpus")
    settings = f"*One `artistream bench` run on a machine with {cpus} CPUs: {frames} frames of `{name}`"
    settings += f" at {size[0]}×{size[1]}." if size else "."
    if fig.get("peak_rss_mb") is None:
        settings += " No memory run (`--quick`)."
    lines = [f"<!-- generated from a run of artistream bench --out {path} by artistream bench --table {path} -->",
             settings + "*", "", "| figure | measured | target |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in table_rows(fig)]
    return "\n".join(lines)
