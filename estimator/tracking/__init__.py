"""Point trackers behind `estimator.tracking.base.PointTracker`: `lk` (CPU) and `cotracker3` (optional)."""

from __future__ import annotations

from estimator.config import TrackingConfig
from estimator.tracking.base import PointTracker, TrackWindow
from estimator.tracking.lk import LKTracker

__all__ = ["LKTracker", "PointTracker", "TrackWindow", "make_tracker"]


def make_tracker(cfg: TrackingConfig, device: str = "auto") -> PointTracker:
    """`tracking.backend`: lk | cotracker3 (needs the `cotracker` package and a checkpoint); `device` is
    `models.device`, where cotracker3 runs (float32: its half-precision accuracy is not measured here)."""
    if cfg.backend == "lk":
        return LKTracker(window=cfg.window, step=cfg.step, backward=cfg.backward,
                         win_size=cfg.lk_win_size, max_level=cfg.lk_max_level, iters=cfg.lk_iters,
                         normalize_sigma=cfg.lk_normalize_sigma, recover_every=cfg.lk_recover_every,
                         anchor_radius=cfg.lk_anchor_radius, anchor_every=cfg.lk_anchor_every,
                         anchor_sample=cfg.lk_anchor_sample,
                         blur_exposure=cfg.lk_blur_exposure, estimate_exposure=cfg.lk_blur_estimate)
    if cfg.backend == "cotracker3":
        # Imported here: the adapter pulls in torch and the optional `cotracker` package.
        from estimator.tracking.cotracker import CoTrackerTracker

        return CoTrackerTracker(checkpoint=cfg.checkpoint, window=cfg.window, step=cfg.step,
                                backward=cfg.backward, device=device)
    raise ValueError(f"tracking.backend: unknown {cfg.backend!r} (lk | cotracker3)")
