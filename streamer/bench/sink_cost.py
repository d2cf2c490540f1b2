"""What saving a Rerun recording costs per frame, held against the frame period: the wall time inside
the sink's `log()` and the process CPU time, which includes Rerun's encoder and writer threads."""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from estimator.frame import Frame
from estimator.types import StepOutput
from streamer.config import VizConfig
from streamer.sources.base import Source


@dataclass
class LogCost:
    frames: int
    frame_period_ms: float
    log_ms_median: float
    log_ms_p95: float
    log_ms_mean: float
    cpu_ms_per_frame: float  # all threads (Rerun encodes and writes in background threads), incl. close
    fraction: float  # max(mean wall, CPU per frame) ÷ frame period: the figure held against ≤ 0.35
    file_mb: float

    def to_json(self) -> dict:
        return dict(self.__dict__)


def measure_log_cost(
    pairs: Iterable[tuple[Frame, StepOutput]],
    path,
    cfg: VizConfig | None = None,
    fps: float = 15.0,
    source: Source | None = None,
) -> LogCost:
    """Cost of saving a recording: log every (frame, output) pair to a fresh `.rrd` at `path`.

    Both the wall time spent inside `log()` and the process CPU time over the whole run (which
    includes Rerun's own encoder and writer threads and the final flush) are measured; the larger,
    per frame, is compared with the frame period. Frames and outputs should be prepared beforehand so
    that producing them is not counted.
    """
    from streamer.sinks import open_sink

    pairs = list(pairs)
    sink = open_sink(f"save:{path}", cfg or VizConfig(), recording_name="log-cost")
    cpu0 = time.process_time()
    if source is not None:
        sink.start(source)
    for frame, out in pairs:
        sink.log(frame, out)
    sink.close()
    cpu = (time.process_time() - cpu0) * 1e3
    n = max(len(pairs), 1)
    ms = np.asarray(sink.log_ms or [0.0])
    period = 1e3 / fps
    cpu_per = cpu / n
    return LogCost(
        frames=len(pairs),
        frame_period_ms=period,
        log_ms_median=float(np.median(ms)),
        log_ms_p95=float(np.percentile(ms, 95)),
        log_ms_mean=float(ms.mean()),
        cpu_ms_per_frame=cpu_per,
        fraction=max(float(ms.mean()), cpu_per) / period,
        file_mb=os.path.getsize(Path(path)) / 2**20,
    )
