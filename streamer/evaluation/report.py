"""The evaluation's figures: tables like the paper's Table 1, yield and failure causes, the per-interaction
CSV, the Markdown report, and the difference between two result folders."""

from __future__ import annotations

import csv
import math
from collections import Counter
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np

from streamer.evaluation.protocol import ESTIMATE_OUTCOMES, Interaction, Outcome

TYPES = ("prismatic", "revolute")
DIFFICULTIES = ("EASY", "HARD")

# ArtiPoint on the real Arti4D recordings (the paper's Tables 1 and 2): other data, for orientation only.
PAPER_ARTI4D = {
    "overall": {"prismatic": (14.54, 0.68), "revolute": (17.14, 0.07, 0.98)},
    "EASY": {"prismatic": (12.63, 0.75), "revolute": (11.66, 0.05, 0.95)},
    "HARD": {"prismatic": (18.03, 0.54), "revolute": (21.10, 0.87, 1.00)},
}


def _mean(values) -> float | None:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(values)) if values else None


def _median(values) -> float | None:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.median(values)) if values else None


def joint_table(rows: list[Interaction]) -> dict:
    """Per ground-truth type over the matched interactions: mean and median θ_err and d (revolute) of
    the estimates, and type accuracy, where a failed estimate counts as a wrong type."""
    out = {}
    for kind in TYPES:
        matched = [r for r in rows if r.gt_type == kind and r.outcome not in (Outcome.MISSED, Outcome.SPURIOUS)]
        theta = [r.theta_err_deg for r in matched]
        out[kind] = {
            "n": len(matched),
            "theta_err_deg": _mean(theta),
            "theta_err_median_deg": _median(theta),
            "type_accuracy": sum(r.pred_type == kind for r in matched) / len(matched) if matched else None,
        }
        if kind == "revolute":
            out[kind]["d_m"] = _mean([r.d_m for r in matched])
            out[kind]["d_median_m"] = _median([r.d_m for r in matched])
        ratios = [r.range_ratio for r in matched if math.isfinite(r.range_ratio)]
        out[kind]["range_ratio_median"] = _median(ratios)
        out[kind]["range_under_half"] = sum(x < 0.5 for x in ratios) / len(ratios) if ratios else None
        out[kind]["range_n"] = len(ratios)
    return out


def yield_of(rows: list[Interaction]) -> dict:
    """Interactions that got an estimate (of either type), of all ground-truth interactions."""
    truth = [r for r in rows if r.outcome is not Outcome.SPURIOUS]
    got = sum(r.outcome in ESTIMATE_OUTCOMES for r in truth)
    return {"interactions": len(truth), "estimated": got, "yield": got / len(truth) if truth else None}


def detection(rows: list[Interaction]) -> dict:
    n_gt = sum(r.outcome is not Outcome.SPURIOUS for r in rows)
    n_match = sum(r.outcome not in (Outcome.SPURIOUS, Outcome.MISSED) for r in rows)
    n_pred = n_match + sum(r.outcome is Outcome.SPURIOUS for r in rows)
    return {"precision": n_match / n_pred if n_pred else None, "recall": n_match / n_gt if n_gt else None,
            "predicted": n_pred, "ground_truth": n_gt, "matched": n_match}


def failure_causes(rows: list[Interaction], by: str) -> dict[str, dict[str, int]]:
    """{cause: {group: count}} over the ground-truth interactions without a correct estimate; `by` is
    a row attribute (difficulty, scene, material)."""
    out: dict[str, Counter] = {}
    for r in rows:
        if r.outcome in (Outcome.ESTIMATED, Outcome.SPURIOUS):
            continue
        key = f"{r.outcome.value}: {r.cause}" if r.outcome in (Outcome.FAILED, Outcome.MISSED) else r.outcome.value
        out.setdefault(key, Counter())[str(getattr(r, by) or "unknown")] += 1
    return {k: dict(v) for k, v in sorted(out.items())}


def summarize(rows: list[Interaction]) -> dict:
    """Everything `metrics.json` holds but the per-sequence details."""
    groups = {
        "by_difficulty": {d: [r for r in rows if r.difficulty == d] for d in DIFFICULTIES},
        "by_scene": {s: [r for r in rows if r.scene == s] for s in sorted({r.scene for r in rows})},
        "by_material": {m: [r for r in rows if r.material == m]
                        for m in sorted({r.material for r in rows if r.material})},
        "by_evidence": {e: [r for r in rows if r.evidence == e]
                        for e in sorted({r.evidence for r in rows if r.evidence})},
    }
    out = {"overall": joint_table(rows), "detection": detection(rows), "yield": yield_of(rows)}
    for name, parts in groups.items():
        out[name] = {k: {**joint_table(v), "detection": detection(v), "yield": yield_of(v)} for k, v in parts.items()}
    out["failure_causes"] = {by: failure_causes(rows, by) for by in ("difficulty", "scene", "material")}
    out["outcomes"] = dict(Counter(r.outcome.value for r in rows))
    return out


def largest_map(odometry: dict) -> dict | None:
    """The map with the most frames that has an ATE: the one a sequence's odometry figure is quoted for."""
    maps = [m for m in (odometry.get("maps") or []) if m.get("ate_m") is not None]
    return max(maps, key=lambda m: m["frames"]) if maps else None


def odometry_summary(odometry: dict[str, dict]) -> dict:
    """Median and mean ATE (% of path, and rotation) over the sequences' largest maps."""
    best = [m for m in (largest_map(o) for o in odometry.values()) if m is not None]
    pct, rot = [m["ate_percent"] for m in best], [m["ate_rot_deg"] for m in best]
    return {"sequences": len(odometry), "with_ate": len(best),
            "ate_percent": {"median": _median(pct), "mean": _mean(pct)},
            "ate_rot_deg": {"median": _median(rot), "mean": _mean(rot)},
            "frames_without_pose": sum(o["no_pose"] for o in odometry.values()),
            "restarts": sum(max(len(o.get("maps") or []) - 1, 0) for o in odometry.values())}


def _f(x, spec: str) -> str:
    """x formatted, or a dash as wide as the spec asks for when x is unknown."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        width = "".join(c for c in spec.split(".")[0] if c.isdigit())
        return "–".rjust(int(width)) if width else "–"
    return format(x, spec)


def format_summary(summary: dict) -> str:
    """The console table."""
    o, det, y = summary["overall"], summary["detection"], summary["yield"]
    p, r = o["prismatic"], o["revolute"]
    return "\n".join([
        "                 θ_err [deg]   d [m]   type acc.   n",
        f"  prismatic      {_f(p['theta_err_deg'], '9.2f')}        –  {_f(p['type_accuracy'], '7.2f')}   {p['n']}",
        f"  revolute       {_f(r['theta_err_deg'], '9.2f')}   {_f(r['d_m'], '6.3f')}  "
        f"{_f(r['type_accuracy'], '7.2f')}   {r['n']}",
        f"  segments: precision {_f(det['precision'], '.2f')}, recall {_f(det['recall'], '.2f')} "
        f"({det['matched']} matched of {det['predicted']} predicted, {det['ground_truth']} true)",
        f"  yield: {y['estimated']} of {y['interactions']} interactions estimated ({_f(y['yield'], '.0%')})",
    ])


def write_csv(path: Path, rows: list[Interaction]) -> None:
    names = [f.name for f in fields(Interaction)]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=names)
        w.writeheader()
        for r in rows:
            d = asdict(r)
            d["outcome"] = r.outcome.value
            w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()})


# -- report.md ------------------------------------------------------------------------------------------

def _table1_rows(label: str, t: dict, det: dict | None, y: dict | None) -> str:
    p, r = t["prismatic"], t["revolute"]
    cells = [label, _f(p["theta_err_deg"], ".2f"), _f(r["theta_err_deg"], ".2f"), _f(r["d_m"], ".3f"),
             _f(p["type_accuracy"], ".2f"), _f(r["type_accuracy"], ".2f"), f"{p['n']} / {r['n']}"]
    if det is not None:
        cells += [_f(det["precision"], ".2f"), _f(det["recall"], ".2f")]
    if y is not None:
        cells += [f"{_f(y['yield'], '.0%')} ({y['estimated']}/{y['interactions']})"]
    return "| " + " | ".join(cells) + " |"


TABLE1_HEAD = ("| | prismatic θ_err [°] | revolute θ_err [°] | revolute d [m] | type acc. prismatic | "
               "type acc. revolute | n (pris. / rev.) |")


def _paper_row(label: str, key: str) -> str:
    (tp, ap), (tr, dr, ar) = PAPER_ARTI4D[key]["prismatic"], PAPER_ARTI4D[key]["revolute"]
    return f"| {label} | {tp:.2f} | {tr:.2f} | {dr:.2f} | {ap:.2f} | {ar:.2f} | – | – | – | – |"


def _cause_table(causes: dict[str, dict[str, int]], groups: list[str]) -> list[str]:
    if not causes:
        return ["No interaction without a correct estimate."]
    lines = ["| cause | " + " | ".join(groups) + " | all |", "|---" * (len(groups) + 2) + "|"]
    for cause, counts in causes.items():
        lines.append(f"| {cause} | " + " | ".join(str(counts.get(g, 0)) for g in groups)
                     + f" | {sum(counts.values())} |")
    return lines


def report_markdown(summary: dict, settings: dict, broken: dict[str, str], plots: list[str]) -> str:
    s = summary
    det_head = " segment precision | segment recall | yield |"
    lines = [
        "# Evaluation report",
        "",
        f"Sequences: {len(s['sequences'])} under `{s['root']}`; poses `{settings['poses']}`, hands "
        f"`{settings['hands'] or 'auto'}`, tracker `{settings['tracker'] or 'config'}`"
        + (f", config {', '.join(settings['config'] + settings['overrides'])}"
           if settings["config"] or settings["overrides"] else "") + ".",
        "Protocol: predicted segments matched to the true interactions by IoU > 0.5; θ_err is the angle "
        "between the axes, d the distance between the axis lines (revolute), type accuracy counts a "
        "failed estimate as wrong; means over the matched interactions. Yield: interactions that got "
        "an estimate, of all true ones.",
        "",
        "## Joints (laid out like the paper's Table 1)",
        "",
        TABLE1_HEAD + det_head,
        "|---" * 10 + "|",
        _table1_rows("**all**", s["overall"], s["detection"], s["yield"]),
    ]
    for d in DIFFICULTIES:
        g = s["by_difficulty"][d]
        lines.append(_table1_rows(d, g, g["detection"], g["yield"]))
    lines += [_paper_row("*paper, Arti4D (real recordings): all*", "overall"),
              _paper_row("*paper, Arti4D: EASY*", "EASY"), _paper_row("*paper, Arti4D: HARD*", "HARD"),
              "",
              "The paper's rows are ArtiPoint on the real Arti4D recordings (its Tables 1 and 2): other "
              "data, shown for orientation, not comparable figure for figure.",
              "",
              "## Per scene", "", TABLE1_HEAD + det_head, "|---" * 10 + "|"]
    for name, g in s["by_scene"].items():
        lines.append(_table1_rows(name, g, g["detection"], g["yield"]))
    if s["by_material"]:
        lines += ["", "## Per front material", "", TABLE1_HEAD + det_head, "|---" * 10 + "|"]
        for name, g in s["by_material"].items():
            lines.append(_table1_rows(name, g, g["detection"], g["yield"]))
    if s.get("by_evidence"):
        lines += ["", "## Per evidence", "",
                  "The estimates by what they came from: the part's tracks, or the hand's trajectory where the "
                  "part's tracks gave no joint or did not follow the hand (the hand cue).", "", TABLE1_HEAD,
                  "|---" * 7 + "|"]
        for name, g in s["by_evidence"].items():
            lines.append(_table1_rows(name, g, None, None))
    if s["overall"]["prismatic"].get("range_n") or s["overall"]["revolute"].get("range_n"):
        lines += ["", "## Range of motion", "",
                  "How much of the part's motion during the interaction the estimate's θ range covers (its "
                  "span over the true one), on the estimates of the right type where the sequence has the "
                  "joint's value per frame: the median ratio, and the share of estimates covering less than "
                  "half.", "",
                  "| | prismatic: n | median | under half | revolute: n | median | under half |",
                  "|---|---|---|---|---|---|---|"]
        groups = [("**all**", s["overall"])] + [(d, s["by_difficulty"][d]) for d in DIFFICULTIES]
        groups += [(f"evidence: {e}", g) for e, g in (s.get("by_evidence") or {}).items()]
        for name, g in groups:
            cells = [name]
            for kind in TYPES:
                t = g[kind]
                cells += [str(t.get("range_n", 0)), _f(t.get("range_ratio_median"), ".2f"),
                          _f(t.get("range_under_half"), ".0%")]
            lines.append("| " + " | ".join(cells) + " |")
    fc = s["failure_causes"]
    lines += ["", "## Failure causes", "",
              "Every true interaction without a correct estimate, by what happened: `missed` (no segment "
              "matched it: none opened, one spanned two interactions, its boundaries were off, or it was "
              "discarded), `failed` (matched, but the estimator gave no joint, with its reason), "
              "`wrong_type`, `unregistered` (its odometry map could not be aligned).", "",
              "### By difficulty", "", *_cause_table(fc["difficulty"], list(DIFFICULTIES)),
              "", "### By scene", "", *_cause_table(fc["scene"], sorted(s["by_scene"]))]
    if fc["material"]:
        lines += ["", "### By front material", "", *_cause_table(fc["material"], sorted(s["by_material"]))]
    if s.get("odometry"):
        lines += ["", "## Odometry", "", "| sequence | frames | without pose | maps | ATE [% of path] | ATE [cm] | "
                  "ATE rot [°] |", "|---|---|---|---|---|---|---|"]
        for name, o in s["odometry"].items():
            maps, big = o.get("maps") or [], largest_map(o)
            lines.append(f"| {name} | {o['frames']} | {o['no_pose']} | {len(maps)} | "
                         + (f"{big['ate_percent']:.2f} | {big['ate_m'] * 100:.1f} | {big['ate_rot_deg']:.2f} |"
                            if big else "– | – | – |"))
        o = s["odometry_summary"]
        lines += ["", f"ATE of each sequence's largest map, aligned on its own frames: median "
                  f"{_f(o['ate_percent']['median'], '.2f')} % of the path "
                  f"(mean {_f(o['ate_percent']['mean'], '.2f')} %), "
                  f"rotation median {_f(o['ate_rot_deg']['median'], '.2f')}°; {o['frames_without_pose']} frames "
                  f"without a pose, {o['restarts']} restarts in a new map."]
        for preset in ("easy", "hard"):
            if preset in o:
                lines.append(f"{preset.capitalize()} sequences: median {_f(o[preset]['ate_percent']['median'], '.2f')} "
                             f"% (mean {_f(o[preset]['ate_percent']['mean'], '.2f')} %) over "
                             f"{o[preset]['with_ate']}.")
    if broken:
        lines += ["", "## Sequences that could not be evaluated", ""]
        lines += [f"- `{name}`: {msg}" for name, msg in broken.items()]
    if plots:
        lines += ["", "## Plots", ""] + [f"![{Path(p).stem}]({p})" for p in plots]
    return "\n".join(lines) + "\n"


# -- comparisons ------------------------------------------------------------------------------------------

def _flatten(d: dict, prefix: str = "") -> dict[str, float]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, int | float) and not isinstance(v, bool) and v is not None:
            out[key] = float(v)
    return out


COMPARED = ("overall", "detection", "yield", "by_difficulty", "by_scene", "by_material", "by_evidence")


def compare(a: dict, b: dict) -> list[tuple[str, float | None, float | None]]:
    """(metric, A, B) for every figure either summary has (None where one lacks it)."""
    fa = _flatten({k: a.get(k, {}) for k in COMPARED})
    fb = _flatten({k: b.get(k, {}) for k in COMPARED})
    return [(k, fa.get(k), fb.get(k)) for k in sorted(set(fa) | set(fb), key=_metric_order)]


def _metric_order(key: str):
    return (COMPARED.index(key.split(".")[0]), key)


def format_compare(diff: list[tuple[str, float | None, float | None]], name_a: str, name_b: str,
                   changed_only: bool = False) -> str:
    width = max((len(k) for k, _, _ in diff), default=10)
    out = [f"A: {name_a}", f"B: {name_b}", f"{'metric':<{width}}  {'A':>10}  {'B':>10}  {'B − A':>10}"]
    for k, x, y in diff:
        delta = None if x is None or y is None else y - x
        if changed_only and (delta is None or abs(delta) < 1e-12) and not (x is None) ^ (y is None):
            continue
        out.append(f"{k:<{width}}  {_f(x, '10.4g')}  {_f(y, '10.4g')}  {_f(delta, '+10.4g'):>10}")
    return "\n".join(out)
