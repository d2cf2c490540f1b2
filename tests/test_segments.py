"""The online segmenter (paper §3.1) against hand-computed intervals."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.segments import Segmenter


def run(signal, **kw):
    seg = Segmenter(**kw)
    events, avgs = [], []
    for t, d in enumerate(signal):
        s = seg.update(t, bool(d))
        events += s.events
        avgs.append(s.avg)
    events += seg.finish()
    return events, np.array(avgs)


def test_open_close_with_corrected_start():
    # Hand visible on frames 20..59. w_h = 6, τ = 0.5: d̄ reaches 0.5 at frame 22 (3 of 6), so the
    # segment opens at 22 and its start moves back by w_h − 1 = 5 to 17; d̄ drops below 0.5 at frame 63
    # (2 of 6), so the last frame inside is 62.
    sig = np.zeros(100, dtype=int)
    sig[20:60] = 1
    events, avgs = run(sig, window=6, threshold=0.5, min_frames=30, max_frames=90)
    assert [e.kind for e in events] == ["opened", "closed"]
    assert events[0].start == 17 and events[0].segment_id == 0
    assert (events[1].start, events[1].end) == (17, 62)
    assert avgs[22] == 0.5 and avgs[21] < 0.5
    assert avgs[62] >= 0.5 and avgs[63] < 0.5


def test_moving_average_ignores_short_flicker():
    sig = np.zeros(120, dtype=int)
    sig[10:70] = 1
    sig[[30, 31, 45]] = 0  # false negatives inside
    sig[[90, 100]] = 1  # isolated false positives outside
    events, _ = run(sig, window=6, threshold=0.5, min_frames=30, max_frames=90)
    assert [e.kind for e in events] == ["opened", "closed"]


def test_short_segment_discarded():
    sig = np.zeros(60, dtype=int)
    sig[10:25] = 1
    events, _ = run(sig, window=6, threshold=0.5, min_frames=30, max_frames=90)
    assert [e.kind for e in events] == ["opened", "discarded"]
    assert "T_min" in events[1].reason


def test_long_segment_discarded_at_once_and_suppressed():
    sig = np.zeros(200, dtype=int)
    sig[10:150] = 1
    seg = Segmenter(window=6, threshold=0.5, min_frames=30, max_frames=90)
    events = []
    for t, d in enumerate(sig):
        s = seg.update(t, bool(d))
        for e in s.events:
            events.append((t, e))
    kinds = [e.kind for _, e in events]
    assert kinds == ["opened", "discarded"]
    t_disc, ev = events[1]
    assert "T_max" in ev.reason
    assert t_disc - ev.start + 1 == 91  # dropped on the first frame beyond T_max
    # Re-arms after the hand leaves: a new interaction afterwards is found.
    sig2 = np.concatenate([sig, np.zeros(20), np.ones(40), np.zeros(20)]).astype(int)
    ev2, _ = run(sig2, window=6, threshold=0.5, min_frames=30, max_frames=90)
    assert [e.kind for e in ev2] == ["opened", "discarded", "opened", "closed"]


def test_back_to_back_segments_do_not_overlap():
    sig = np.zeros(200, dtype=int)
    sig[10:60] = 1
    sig[64:120] = 1  # the second starts soon after: its moved-back start must not reach into the first
    events, _ = run(sig, window=6, threshold=0.5, min_frames=30, max_frames=90)
    closed = [e for e in events if e.kind == "closed"]
    assert len(closed) == 2
    assert closed[1].start > closed[0].end


def test_finish_closes_open_segment():
    sig = np.zeros(80, dtype=int)
    sig[30:] = 1
    events, _ = run(sig, window=6, threshold=0.5, min_frames=30, max_frames=90)
    assert [e.kind for e in events] == ["opened", "closed"]
    assert events[1].end == 79


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=300), st.integers(1, 10), st.floats(0.05, 1.0))
def test_events_are_well_formed(sig, w, tau):
    events, avgs = run(sig, window=w, threshold=tau, min_frames=5, max_frames=40)
    open_id = None
    last_end = -1
    for e in events:
        if e.kind == "opened":
            assert open_id is None
            open_id = e.segment_id
            assert e.start > last_end and e.start >= 0
        else:
            assert e.segment_id == open_id
            assert e.start <= e.end and e.start > last_end
            n = e.end - e.start + 1
            if e.kind == "closed":
                assert 5 <= n <= 40
            last_end = e.end
            open_id = None
    assert open_id is None
    assert np.all((avgs >= 0) & (avgs <= 1))
