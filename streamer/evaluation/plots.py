"""The evaluation's plots, as PNG files (matplotlib's Agg backend: no display needed)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from streamer.evaluation.protocol import Interaction, Outcome  # noqa: E402

OUTCOME_COLOURS = {
    Outcome.ESTIMATED: "#2e7d32", Outcome.WRONG_TYPE: "#f9a825", Outcome.FAILED: "#c62828",
    Outcome.UNREGISTERED: "#6a1b9a", Outcome.MISSED: "#9e9e9e", Outcome.SPURIOUS: "#1565c0",
}
TYPES = ("prismatic", "revolute")


def _finite(x) -> bool:
    return x is not None and math.isfinite(x)


def theta_cdf(rows: list[Interaction], path: Path) -> Path:
    """Fraction of the true interactions of each type whose θ_err is at most x, per difficulty. An
    interaction without an estimate never counts, so each curve ends at its yield."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, kind in zip(axes, TYPES, strict=True):
        for diff, style in (("EASY", "-"), ("HARD", "--"), (None, ":")):
            mine = [r for r in rows if r.gt_type == kind and r.outcome is not Outcome.SPURIOUS
                    and (diff is None or r.difficulty == diff)]
            if not mine:
                continue
            errs = sorted(max(r.theta_err_deg, 1e-3) for r in mine if r.has_estimate and _finite(r.theta_err_deg))
            xs = [1e-3, *[e for e in errs for _ in (0, 1)], 180.0]
            ys = [0.0, *[v for i in range(len(errs)) for v in (i / len(mine), (i + 1) / len(mine))],
                  len(errs) / len(mine)]
            ax.plot(xs, ys, style, label=f"{diff or 'all'} ({len(errs)}/{len(mine)} estimated)")
        ax.set_xscale("log")
        ax.set_xlim(0.05, 180)
        ax.set_ylim(0, 1.02)
        ax.set_title(f"{kind} joints")
        ax.set_xlabel("θ_err [deg]")
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_lines():
            ax.legend(loc="upper left", fontsize=8)
    axes[0].set_ylabel("fraction of true interactions")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def scene_bars(summary: dict, path: Path) -> Path:
    """Per scene: mean θ_err per type, and yield and type accuracy."""
    scenes = list(summary["by_scene"])
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    w = 0.38
    xs = range(len(scenes))
    for k, kind in enumerate(TYPES):
        vals = [summary["by_scene"][s][kind]["theta_err_deg"] for s in scenes]
        a.bar([x + (k - 0.5) * w for x in xs], [v if v is not None else 0 for v in vals], w, label=kind)
    a.set_xticks(list(xs), scenes)
    a.set_ylabel("mean θ_err [deg]")
    a.set_title("axis error of the estimates")
    a.legend(fontsize=8)
    series = [("yield", lambda g: g["yield"]["yield"]),
              ("type acc. prismatic", lambda g: g["prismatic"]["type_accuracy"]),
              ("type acc. revolute", lambda g: g["revolute"]["type_accuracy"])]
    w = 0.27
    for k, (label, get) in enumerate(series):
        vals = [get(summary["by_scene"][s]) for s in scenes]
        b.bar([x + (k - 1) * w for x in xs], [v if v is not None else 0 for v in vals], w, label=label)
    b.set_xticks(list(xs), scenes)
    b.set_ylim(0, 1.05)
    b.set_title("yield and type accuracy")
    b.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sequence_plot(record: dict, rows: list[Interaction], path: Path) -> Path:
    """One sequence: the true interactions against the estimated segments (coloured by outcome), and
    the convergence of each live estimate."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(11, 6.5), gridspec_kw={"height_ratios": [1, 2]})
    for g in record["ground_truth"]:
        top.broken_barh([(g["start"], g["end"] - g["start"] + 1)], (1.1, 0.8), color="#455a64")
        top.text(g["start"], 2.0, g["object"] or "", fontsize=7, va="bottom")
    for r in rows:
        if r.pred_start >= 0:
            top.broken_barh([(r.pred_start, r.pred_end - r.pred_start + 1)], (0.1, 0.8),
                            color=OUTCOME_COLOURS[r.outcome])
        elif r.outcome is Outcome.MISSED:
            top.broken_barh([(r.gt_start, r.gt_end - r.gt_start + 1)], (1.1, 0.8), facecolor="none",
                            edgecolor=OUTCOME_COLOURS[Outcome.MISSED], hatch="//")
    for start, end, _ in record["discarded"]:
        top.broken_barh([(start, end - start + 1)], (0.1, 0.8), facecolor="none", edgecolor="#9e9e9e",
                        hatch="..")
    top.set_xlim(0, max(record["frames"], 1))
    top.set_ylim(0, 2.6)
    top.set_yticks([0.5, 1.5], ["estimated", "true"])
    top.set_xlabel("frame")
    top.set_title(record["key"])
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in OUTCOME_COLOURS.values()]
    top.legend(handles, [o.value for o in OUTCOME_COLOURS], fontsize=7, ncol=6, loc="upper center",
               bbox_to_anchor=(0.5, -0.35), frameon=False)
    for curve in record["convergence"]:
        ys = [max(v, 1e-2) for v in curve["theta_err_deg"]]
        line, = bottom.plot(curve["frames_since_open"], ys, marker=".", ms=3,
                            label=f"{curve['object']} (segment {curve['segment']})")
        final = curve["final"]
        if _finite(final["theta_err_deg"]):  # the result at segment close, after the batch refinement
            bottom.plot([final["frames_since_open"]], [max(final["theta_err_deg"], 1e-2)], "*", ms=9,
                        color=line.get_color())
    bottom.set_yscale("log")
    bottom.set_xlabel("frames since the segment opened")
    bottom.set_ylabel("live θ_err [deg] (★ final)")
    bottom.grid(True, which="both", alpha=0.3)
    if record["convergence"]:
        bottom.legend(fontsize=7, ncol=2)
    else:
        bottom.text(0.5, 0.5, "no live estimate", transform=bottom.transAxes, ha="center")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
