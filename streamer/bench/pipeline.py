"""The whole pipeline timed: decoding alone, the estimator run as `artistream run` runs it, a sink that
keeps what the latency figures need, and the memory run in a fresh process."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from streamer.bench.memory import peak_rss_mb, rss_mb


def decode_bench(seq: Path) -> dict:
    """Decode + associate in fast playback: frames/s and RSS along the way (memory must stay flat)."""
    from streamer.playback import Playback
    from streamer.sources import open_source

    t0 = time.perf_counter()
    source = open_source(seq)
    open_s = time.perf_counter() - t0
    rss, t0 = {}, time.perf_counter()
    n = 0
    for n, _ in enumerate(Playback(source), 1):
        if n in (1, 1000, 2000, len(source)):
            rss[n] = rss_mb()
    wall = time.perf_counter() - t0
    return {"frames": n, "fps": n / wall, "open_s": open_s, "rss_mb": rss,
            "rss_growth_mb": rss[max(rss)] - rss[min(k for k in rss if k >= min(1000, max(rss)))]}


class RecordingSink:
    """A sink that keeps what the latency figures need and, optionally, the RSS along the stream."""

    wait_on_close = False

    def __init__(self, rss_at=()):
        self.opened, self.first_estimate, self.close_ms = {}, {}, []
        self.rss_at, self.rss = set(rss_at), {}
        self.n = 0

    def start(self, source):
        pass

    def warn(self, message, frame=None):
        pass

    def close(self):
        pass

    def log(self, frame, out):
        self.n += 1
        for e in out.events:
            if e.kind == "opened":
                self.opened[e.segment_id] = out.frame
        if out.estimate is not None and out.segment_id is not None:
            self.first_estimate.setdefault(out.segment_id, out.frame)
        if out.results:
            self.close_ms.append(out.timings_ms.get("backend", 0.0))
        if self.n in self.rss_at:
            self.rss[self.n] = rss_mb()


def run_once(seq: Path, cfg, sink=None, **kw):
    """`artistream run SEQ` with ground-truth poses, fast playback and no viewer unless `kw` says
    otherwise (`poses=`, `playback=`, `rerun=`); returns (results, wall seconds)."""
    from streamer.commands.run import run_sequence

    args = argparse.Namespace(seq=str(seq), poses="gt", playback="fast", rerun="none", results=None, start=0,
                              frames=None, strict=False, quiet=True, config=[], overrides=[])
    for k, v in kw.items():
        setattr(args, k, v)
    t0 = time.perf_counter()
    out = run_sequence(args, cfg, sink=sink)
    return out.results, time.perf_counter() - t0


def memory_run(seq: str, files: list[str], overrides: list[str]) -> dict:
    """In a fresh process, so that peak RSS is this run's alone (its allocator tuned as `artistream`'s)."""
    from streamer.allocator import keep_freed_memory
    from streamer.config import load_config

    keep_freed_memory()
    sink = RecordingSink(rss_at=(1, 1000, 2000, 3000))
    results, wall = run_once(Path(seq), load_config(files, overrides), sink=sink)
    return {"frames": results["frames"], "fps": results["frames"] / wall, "rss_mb": sink.rss,
            "peak_rss_mb": peak_rss_mb()}
