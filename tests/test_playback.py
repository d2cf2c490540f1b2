"""Playback: fast gives every frame; realtime behaves like a camera for a slow consumer."""

import time

import numpy as np
import pytest

from estimator.frame import Frame
from streamer.errors import FrameError, InputError
from streamer.playback import Playback, Skipped, parse_playback


class FakeSource:
    name = "fake"

    def __init__(self, n=40, fps=100.0, corrupt=()):
        self.timestamps = np.arange(n) / fps
        self.corrupt = set(corrupt)
        self.decoded = 0

    def __len__(self):
        return len(self.timestamps)

    def __getitem__(self, i):
        self.decoded += 1
        if i in self.corrupt:
            raise FrameError(f"frame_{i}.jpg: cannot decode image")
        z = np.zeros((2, 2))
        return Frame(i, float(self.timestamps[i]), np.zeros((2, 2, 3), np.uint8), z.astype(np.float32), np.eye(3))


def test_fast_gives_every_frame_in_order_and_marks_corrupt_ones():
    items = list(Playback(FakeSource(30, corrupt={4, 7})))
    assert [x.index for x in items] == list(range(30))
    assert [x.index for x in items if isinstance(x, Skipped)] == [4, 7]


def test_fast_drops_nothing_for_a_slow_consumer():
    pb = Playback(FakeSource(20), prefetch=2)
    got = []
    for frame in pb:
        time.sleep(0.01)
        got.append(frame.index)
    assert got == list(range(20)) and pb.dropped == 0


def test_realtime_slow_consumer_gets_newest_and_counts_drops():
    src = FakeSource(60, fps=100.0)  # 0.6 s of stream
    pb = Playback(src, realtime=True, buffer=1)
    got = []
    for frame in pb:
        got.append(frame.index)
        time.sleep(0.045)  # ~4.5 frame periods per frame
    assert got == sorted(got) and got[-1] >= 55
    assert len(got) + pb.dropped == 60  # every frame is either consumed or counted as dropped
    assert pb.dropped >= 30
    gaps = np.diff(got)
    assert np.median(gaps) >= 3  # the consumer skips ahead to the newest frame


def test_realtime_fast_consumer_drops_nothing_and_keeps_time():
    pb = Playback(FakeSource(20, fps=50.0), realtime=True, speed=2.0)  # 0.4 s of stream at 2x
    t0 = time.perf_counter()
    got = [f.index for f in pb]
    elapsed = time.perf_counter() - t0
    assert got == list(range(20)) and pb.dropped == 0
    assert elapsed >= 0.18  # released at their timestamps, not as fast as possible


def test_stopping_early_ends_the_decoder():
    src = FakeSource(1000)
    for frame in Playback(src, prefetch=4):
        if frame.index == 3:
            break
    time.sleep(0.3)
    assert src.decoded <= 10  # bounded queue: decoding did not run ahead of the consumer


@pytest.mark.parametrize("spec, expected", [("fast", (False, 1.0)), ("realtime", (True, 1.0)),
                                            ("realtime:2.5", (True, 2.5))])
def test_parse_playback(spec, expected):
    assert parse_playback(spec) == expected


@pytest.mark.parametrize("spec", ["slow", "realtime:0", "realtime:x", "fast:2"])
def test_parse_playback_rejects(spec):
    with pytest.raises(InputError, match="--playback"):
        parse_playback(spec)


def test_realtime_queue_absorbs_an_occasional_slow_frame():
    """A consumer faster than the camera on average, but 2.5 frame periods late every 8th frame (the
    estimator's chunk updates), loses nothing with the default 4-frame queue and loses frames with a
    one-slot buffer; the queue never holds more than `buffer` frames."""
    def consume(pb):
        got = []
        for n, frame in enumerate(pb):
            got.append(frame.index)
            time.sleep(0.05 if n % 8 == 7 else 0.004)  # 2.5 frame periods late, else 5x faster
        return got

    pb = Playback(FakeSource(48, fps=50.0), realtime=True)
    assert consume(pb) == list(range(48)) and pb.dropped == 0
    pb = Playback(FakeSource(48, fps=50.0), realtime=True, buffer=1)
    got = consume(pb)
    assert pb.dropped > 0 and len(got) + pb.dropped == 48
