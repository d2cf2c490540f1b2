"""Front-end latency benchmark (issue 4): per-stage {median, p95, mean} ms per frame.

`artistream bench` calls `bench_frontend(source)`; without a source it renders a short synthetic
sequence first (`streamer.synth.generate`). The query budget is set to `tracks` so that the tracker
carries about that many points once an interaction is under way; figures are reported over the frames
inside interactions (where the front-end does its work) and over all frames.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from estimator.config import EstimatorConfig
from estimator.frontend import STAGES, FrontEnd
from estimator.hands import make_hand_detector
from estimator.tracking import make_tracker


def _stats(values: list[float]) -> dict[str, float]:
    if not values:
        return {"median": float("nan"), "p95": float("nan"), "mean": float("nan")}
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "mean": float(a.mean())}


def bench_frontend(source=None, cfg: EstimatorConfig | None = None, tracks: int = 300, hands: str = "auto",
                   max_frames: int | None = None, workdir: str | Path | None = None) -> dict:
    """Run the front-end over `source` (a `streamer.sources` Source) and time it.

    Returns {"frames", "frames_in_segments", "tracks_median", "size", "per_stage_ms": {stage: {median,
    p95, mean}} over frames in segments, "per_stage_ms_all": the same over all frames, "fps"}.
    """
    if source is None:
        from streamer.sources.arti4d import Arti4DSequence
        from streamer.synth import generate

        root = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="artistream-bench-"))
        seq_dir = generate(root / "bench_kitchen", scene="kitchen", preset="easy", seed=0,
                           frames=max_frames or 200, size=(640, 480), progress=False)
        source = Arti4DSequence(seq_dir)
    cfg = cfg or EstimatorConfig()
    cfg = dataclasses.replace(cfg, queries=dataclasses.replace(cfg.queries, max_queries=int(tracks)))
    fe = FrontEnd(cfg, make_hand_detector(hands, source.gt.has_hand_masks), make_tracker(cfg.tracking))
    n = len(source) if max_frames is None else min(len(source), max_frames)
    inside: dict[str, list[float]] = {s: [] for s in STAGES}
    every: dict[str, list[float]] = {s: [] for s in STAGES}
    ntracks: list[int] = []
    size = None
    t0 = time.perf_counter()
    for i in range(n):
        frame = source[i]
        size = frame.size
        out = fe.step(frame)
        for s in STAGES:
            every[s].append(out.timings_ms.get(s, 0.0))
        if out.segment_id is not None or out.closed_tracks is not None:
            for s in STAGES:
                inside[s].append(out.timings_ms.get(s, 0.0))
            if out.tracks_uv is not None:
                ntracks.append(len(out.tracks_uv))
    fe.finish()
    wall = time.perf_counter() - t0
    return {
        "frames": n,
        "frames_in_segments": len(inside["frontend"]),
        "tracks_median": float(np.median(ntracks)) if ntracks else 0.0,
        "size": list(size) if size else None,
        "per_stage_ms": {s: _stats(v) for s, v in inside.items()},
        "per_stage_ms_all": {s: _stats(v) for s, v in every.items()},
        "fps": n / wall if wall > 0 else float("nan"),  # includes decoding the frames
    }


if __name__ == "__main__":  # python -m streamer.bench_frontend SEQ_DIR
    import json
    import sys

    from streamer.sources.arti4d import Arti4DSequence

    src = Arti4DSequence(sys.argv[1]) if len(sys.argv) > 1 else None
    print(json.dumps(bench_frontend(src), indent=1))
