"""The front-end alone: per-stage {median, p95, mean} ms per frame (`bench_frontend`), and its tracks
scored against a generated sequence's ground truth (`eval_frontend`, pooled by `summarize_frontend`).

`artistream bench` calls `bench_frontend(source)`; `artistream bench frontend time|eval SEQ...` runs
either on given sequences. Without a source `bench_frontend` renders a short synthetic sequence first
(`streamer.synth.generate`). The query budget is set to `tracks` so that the tracker carries about that
many points once an interaction is under way; figures are reported over the frames inside interactions
(where the front-end does its work) and over all frames.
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
                   max_frames: int | None = None, workdir: str | Path | None = None,
                   repeats: int = 1) -> dict:
    """Run the front-end over `source` (a `streamer.sources` Source) and time it.

    Returns {"frames", "frames_in_segments", "tracks_median", "size", "per_stage_ms": {stage: {median,
    p95, mean}} over frames in segments, "per_stage_ms_all": the same over all frames, "fps", "repeats"}.
    With `repeats` > 1 the sequence is run that many times and each frame's stage times are the minimum
    over the runs: on a shared machine this removes most of the other processes' interference.
    """
    if source is None:
        from streamer.sources.arti4d import Arti4DSequence
        from streamer.synth import generate

        root = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="artistream-bench-"))
        seq_dir = generate(root / "bench_kitchen", scene="kitchen", preset="easy", seed=0,
                           frames=max_frames or 200, size=(640, 480), progress=False)
        source = Arti4DSequence(seq_dir)
    cfg = cfg or EstimatorConfig()
    # Enough corners per keyframe that the tracker reaches `tracks` points within an interaction.
    q = dataclasses.replace(cfg.queries, max_queries=int(tracks),
                            max_feat_points=max(cfg.queries.max_feat_points, int(tracks) // 4))
    cfg = dataclasses.replace(cfg, queries=q)
    n = len(source) if max_frames is None else min(len(source), max_frames)
    frames = [source[i] for i in range(n)] if repeats > 1 else None
    best = np.full((n, len(STAGES)), np.inf)
    in_seg = np.zeros(n, dtype=bool)
    ntracks: list[int] = []
    size = None
    t0 = time.perf_counter()
    for rep in range(max(1, repeats)):
        hand_detector = make_hand_detector(hands, source.gt.has_hand_masks, cfg=cfg)
        fe = FrontEnd(cfg, hand_detector, make_tracker(cfg.tracking, cfg.models.device))
        for i in range(n):
            frame = frames[i] if frames is not None else source[i]
            size = frame.size
            out = fe.step(frame)
            best[i] = np.minimum(best[i], [out.timings_ms.get(s, 0.0) for s in STAGES])
            if rep == 0 and (out.segment_id is not None or out.closed_tracks is not None):
                in_seg[i] = True
                if out.tracks_uv is not None:
                    ntracks.append(len(out.tracks_uv))
        fe.finish()
    wall = (time.perf_counter() - t0) / max(1, repeats)
    inside = {s: best[in_seg, k].tolist() for k, s in enumerate(STAGES)}
    every = {s: best[:, k].tolist() for k, s in enumerate(STAGES)}
    return {
        "frames": n,
        "frames_in_segments": len(inside["frontend"]),
        "tracks_median": float(np.median(ntracks)) if ntracks else 0.0,
        "size": list(size) if size else None,
        "per_stage_ms": {s: _stats(v) for s, v in inside.items()},
        "per_stage_ms_all": {s: _stats(v) for s, v in every.items()},
        "fps": n / wall if wall > 0 else float("nan"),  # includes decoding the frames
        "repeats": max(1, repeats),
    }


# -- accuracy against the generator's ground truth -------------------------------------------------
# Ground-truth visibility of a query point in another frame: it projects into the image onto its own part
# (label image), at the depth the sensor measured there (within DEPTH_TOL: m + fraction of depth), and
# its surface faces the camera at less than GRAZING_DEG from the viewing ray.
DEPTH_TOL = (0.02, 0.02)
GRAZING_DEG = 80.0


def _iou(a, b) -> float:
    return max(0, min(a[1], b[1]) - max(a[0], b[0]) + 1) / (max(a[1], b[1]) - min(a[0], b[0]) + 1)


def _prf(tv: np.ndarray, gv: np.ndarray, mask: np.ndarray) -> tuple[float, float, float]:
    """Precision, recall, F1 of predicted visibility tv against ground truth gv within mask."""
    tp = np.sum(tv & gv & mask)
    p = tp / max(1, np.sum(tv & mask))
    r = tp / max(1, np.sum(gv & mask))
    return float(p), float(r), float(2 * p * r / max(1e-12, p + r))


def _counts(tv: np.ndarray, gv: np.ndarray, mask: np.ndarray) -> tuple[int, int, int]:
    """(true positives, predicted visible, truly visible) within mask, for pooling F1 over segments."""
    return int(np.sum(tv & gv & mask)), int(np.sum(tv & mask)), int(np.sum(gv & mask))


def summarize_frontend(runs: list[dict]) -> dict:
    """Pooled figures over `eval_frontend` results: detection over all cues; 2-D error over every
    visible track sample; visibility P/R/F1 over every (frame, track) cell; the on-part fraction over
    every surviving track. Per-segment means hide small segments' weight; these do not."""
    hit = sum(round(r["detection"]["recall"] * len(r["detection"]["cues"])) for r in runs)
    n_cues = sum(len(r["detection"]["cues"]) for r in runs)
    good = sum(round(r["detection"]["precision"] * len(r["detection"]["segments"])) for r in runs)
    n_seg = sum(len(r["detection"]["segments"]) for r in runs)
    segs = [g for r in runs for g in r["segments"]]
    errs = np.concatenate([g["errors_px"] for g in segs]) if segs else np.zeros(0)

    def f1(span):
        tp, npred, ntrue = (sum(g["vis_counts"][span][i] for g in segs) for i in range(3))
        p, r = tp / max(1, npred), tp / max(1, ntrue)
        return {"precision": p, "recall": r, "f1": 2 * p * r / max(1e-12, p + r)}

    dyn = np.array([g["dynamic"] for g in segs], float)
    on = np.array([g["dynamic_on_part"] for g in segs], float)
    ok = dyn > 0
    return {
        "sequences": len(runs), "segments": len(segs),
        "detection": {"recall": hit / max(1, n_cues), "precision": good / max(1, n_seg), "cues": n_cues},
        "median_err_px": float(np.median(errs)) if len(errs) else float("nan"),
        "visibility": {"segment": f1("segment"), "lifetime": f1("lifetime")},
        "dynamic_on_part": float((dyn[ok] * on[ok]).sum() / dyn[ok].sum()) if ok.any() else float("nan"),
        "segments_without_dynamic_tracks": int((~ok).sum()),
    }


def eval_frontend(seq_dir, hands: str = "oracle", cfg: EstimatorConfig | None = None,
                  keep_arrays: bool = False) -> dict:
    """Run the front-end (LK) on a synthetic sequence and score it against `streamer.synth.truth`:

    - detection: recall / precision of the closed segments against the verified cues (IoU > 0.5);
    - per closed segment: median 2-D error of the tracks the tracker calls visible where the ground
      truth does too; visibility precision / recall / F1 against ground-truth visibility (the point
      projects into the image onto its own part, label image), over all the segment's frames and over
      each track's lifetime (first to last frame it has a position); the fraction of the tracks that
      survive the filters (`dynamic`) lying on the interacted part.

    `keep_arrays` adds each segment's arrays (tracks, predicted and true visibility, true positions,
    query frames, part labels) under "arrays", for plotting.
    """
    from pathlib import Path

    from streamer.sources.arti4d import Arti4DSequence
    from streamer.synth.truth import depth_normals, load_axes, load_truth, move_normals, move_pixels, read_cues

    seq_dir = Path(seq_dir)
    src = Arti4DSequence(seq_dir)
    truth, axes = load_truth(seq_dir), load_axes(seq_dir)
    cues = read_cues(seq_dir)
    cfg = cfg or EstimatorConfig()
    trk = make_tracker(cfg.tracking, cfg.models.device)
    snaps = []
    start = trk.start

    def snapshot_then_start():  # keep the segment's 2-D tracks before the front-end resets the tracker
        if trk.num_frames:
            snaps.append((trk.tracks(), trk.query_frames()))
        start()

    trk.start = snapshot_then_start
    fe = FrontEnd(cfg, make_hand_detector(hands, src.gt.has_hand_masks, cfg=cfg), trk)
    closed = []
    for i in range(len(src)):
        out = fe.step(src[i])
        if out.closed_tracks is not None:
            closed.append((out.closed_tracks, *snaps[-1]))
    for out in fe.finish():
        if out.closed_tracks is not None:
            closed.append((out.closed_tracks, *snaps[-1]))
    pred = [(int(w.frames[0]), int(w.frames[-1])) for w, _, _ in closed]
    gt = [(a, b) for a, b, _ in cues]
    hit_gt = [any(_iou(p, g) > 0.5 for p in pred) for g in gt]
    hit_pred = [any(_iou(p, g) > 0.5 for g in gt) for p in pred]
    det = {"recall": float(np.mean(hit_gt)) if gt else float("nan"),
           "precision": float(np.mean(hit_pred)) if pred else 0.0, "cues": gt, "segments": pred}
    K = src[0].K
    T_wc = src.gt.T_wc
    segs = []
    for world, tw, qf in closed:
        fr = tw.frames
        T, N = tw.visible.shape
        if N == 0:
            continue
        gvis = np.zeros((T, N), bool)
        gt_uv = np.full((T, N, 2), np.nan)
        part = np.full(N, -1)
        for f_q in np.unique(qf):
            ids = np.flatnonzero(qf == f_q)
            q = int(np.flatnonzero(fr == f_q)[0])
            uv = tw.uv[q, ids].astype(float)
            lab_q = truth.labels(int(f_q))
            depth_q = src[int(f_q)].depth
            iu, iv = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
            lab = lab_q[iv, iu].astype(int)
            z = depth_q[iv, iu].astype(float)
            part[ids] = lab
            ok = (lab != 255) & (z > 0)
            n_q = depth_normals(depth_q, np.stack([iu, iv], 1)[ok], K)
            for r in range(T):
                f_r = int(fr[r])
                uv_r, z_r = move_pixels(uv[ok], z[ok], lab[ok], int(f_q), f_r, K, T_wc, axes, truth)
                sel = ids[ok]
                gt_uv[r, sel] = uv_r
                H, W = lab_q.shape
                inside = ((z_r > 0) & (uv_r[:, 0] >= 0) & (uv_r[:, 0] <= W - 1)
                          & (uv_r[:, 1] >= 0) & (uv_r[:, 1] <= H - 1))
                vis = np.zeros(len(sel), bool)
                if np.any(inside):
                    lab_r, depth_r = truth.labels(f_r), src[f_r].depth
                    ju = np.rint(uv_r[inside, 0]).astype(int)
                    jv = np.rint(uv_r[inside, 1]).astype(int)
                    seen = lab_r[jv, ju] == lab[ok][inside]
                    # Self-occlusion (a door's face turned away is hidden by the door itself): the
                    # label agrees, the depth does not; where the sensor has no depth, trust the label.
                    d = depth_r[jv, ju].astype(float)
                    seen &= (d <= 0) | (np.abs(z_r[inside] - d) < DEPTH_TOL[0] + DEPTH_TOL[1] * d)
                    # Seen edge-on (> GRAZING_DEG from the surface normal) a patch has no appearance
                    # left to track; nor has a back-facing one.
                    n_r = move_normals(n_q, lab[ok], int(f_q), f_r, T_wc, axes, truth)[inside]
                    p_r = np.stack([(uv_r[inside, 0] - K[0, 2]) / K[0, 0], (uv_r[inside, 1] - K[1, 2]) / K[1, 1],
                                    np.ones(int(inside.sum()))], 1)
                    cos_view = -np.sum(n_r * p_r, 1) / np.linalg.norm(p_r, axis=1)
                    seen &= ~(cos_view < np.cos(np.radians(GRAZING_DEG)))  # NaN normal: label and depth only
                    vis[inside] = seen
                gvis[r, sel] = vis
        scored = part != 255
        tv = tw.visible & scored[None]
        gv = gvis & scored[None]
        has = np.isfinite(tw.uv[..., 0])
        rows = np.arange(T)[:, None]
        first = np.where(has.any(0), has.argmax(0), T)
        last = np.where(has.any(0), T - 1 - has[::-1].argmax(0), -1)
        life = (rows >= first[None]) & (rows <= last[None])
        best = max(cues, key=lambda c: min(c[1], fr[-1]) - max(c[0], fr[0]))
        k = truth.names.index(best[2]) + 1
        both = tv & gv
        missed = gv & ~tv  # where the ground truth sees a point the tracker does not: before its track
        n_missed = max(1, int(missed.sum()))  # starts, inside its life, or after it ended
        miss = {"before": float((missed & (rows < first[None])).sum() / n_missed),
                "inside": float((missed & life).sum() / n_missed),
                "after": float((missed & (rows > last[None])).sum() / n_missed),
                "on_part": float((missed & (part == k)[None]).sum() / n_missed),
                "part_recall": _prf(tv, gv, np.broadcast_to((part == k)[None], tv.shape))[1]}
        err = np.linalg.norm(tw.uv - gt_uv, axis=2)[both]
        dyn = world.dynamic
        segs.append({
            "segment": [int(fr[0]), int(fr[-1])], "object": best[2], "tracks": int(N),
            "dynamic": int(dyn.sum()),
            "median_err_px": float(np.median(err)) if len(err) else float("nan"),
            "p90_err_px": float(np.percentile(err, 90)) if len(err) else float("nan"),
            "vis_prf_segment": _prf(tv, gv, np.ones_like(tv)), "vis_prf_lifetime": _prf(tv, gv, life),
            "vis_counts": {"segment": _counts(tv, gv, np.ones_like(tv)), "lifetime": _counts(tv, gv, life)},
            "errors_px": err.astype(np.float32),
            "missed_where": miss,
            "dynamic_on_part": float(np.mean(part[dyn] == k)) if dyn.any() else float("nan"),
            "tracks_on_part": float(np.mean(part[scored] == k)) if scored.any() else float("nan"),
        })
        if keep_arrays:
            segs[-1]["arrays"] = {"tracks": tw, "visible": tv, "true_visible": gv, "true_uv": gt_uv,
                                  "query_frames": qf, "part": part, "part_label": k}
    return {"sequence": seq_dir.name, "hands": hands, "detection": det, "segments": segs}

