"""The online segmenter (paper §3.1) against hand-computed intervals."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.segments import Segmenter


def run(signal, contact=None, **kw):
    seg = Segmenter(**kw)
    events, avgs = [], []
    for t, d in enumerate(signal):
        s = seg.update(t, bool(d), None if contact is None else contact[t])
        events += s.events
        avgs.append(s.avg)
    events += seg.finish()
    return events, np.array(avgs)


PAPER = dict(window=6, threshold=0.5, min_frames=30, max_frames=90)  # the paper's w_h, τ_h, T_min, T_max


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
    check_well_formed(*run(sig, window=w, threshold=tau, min_frames=5, max_frames=40))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.sampled_from([True, False, None])), min_size=1, max_size=300),
       st.integers(1, 10), st.floats(0.05, 1.0), st.integers(1, 15))
def test_events_are_well_formed_in_contact_mode(sig, w, tau, release):
    d, c = [x[0] for x in sig], [x[1] for x in sig]
    check_well_formed(*run(d, c, window=w, threshold=tau, min_frames=5, max_frames=40, mode="contact",
                           release=release))


def check_well_formed(events, avgs):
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


def contact_signal(n, *spans):
    c = [False] * n
    for a, b in spans:
        c[a:b + 1] = [True] * (b - a + 1)
    return c


def test_contact_splits_two_interactions_of_a_hand_that_stays_in_view():
    # The hand is in view on 10..229 and touches on 20..70 and 120..170. The paper's rule sees one
    # 220-frame interval and drops it past T_max. In contact mode c̄ drops below τ at 74, the segment
    # closes 10 frames later (end 82) and the next opens when c̄ is back at 122 (start 117).
    d = [10 <= t <= 229 for t in range(260)]
    c = contact_signal(260, (20, 70), (120, 170))
    events, _ = run(d, c, **PAPER)
    assert [e.kind for e in events] == ["opened", "discarded"] and "T_max" in events[1].reason
    events, _ = run(d, c, **PAPER, mode="contact", release=10)
    closed = [(e.start, e.end) for e in events if e.kind == "closed"]
    assert [e.kind for e in events] == ["opened", "closed", "opened", "closed"]
    assert closed == [(7, 82), (117, 182)]


def test_contact_finds_the_interaction_of_a_hand_that_never_leaves_the_view():
    d = [True] * 300
    c = contact_signal(300, (150, 200))
    assert [e.kind for e in run(d, c, **PAPER)[0]] == ["opened", "discarded"]
    events, _ = run(d, c, **PAPER, mode="contact", release=10)
    assert [e.kind for e in events] == ["opened", "discarded", "opened", "closed"]
    assert (events[3].start, events[3].end) == (147, 212)


def test_contact_that_cannot_be_told_keeps_the_papers_rule():
    d = np.zeros(400, dtype=bool)
    d[20:60] = d[100:250] = d[300:315] = True
    paper, _ = run(d, **PAPER)
    unknown, _ = run(d, [None] * 400, **PAPER, mode="contact", release=10)
    assert unknown == paper and [e.kind for e in paper] == ["opened", "closed", "opened", "discarded",
                                                            "opened", "discarded"]


def test_a_touch_past_T_max_waits_for_the_release_then_the_next_touch():
    d = [10 <= t <= 329 for t in range(360)]
    c = contact_signal(360, (20, 150), (200, 250))
    events, _ = run(d, c, **PAPER, mode="contact", release=10)
    assert [e.kind for e in events] == ["opened", "discarded", "opened", "closed"]
    assert events[1].end == 97 and (events[2].start, events[3].end) == (197, 262)


def test_a_release_does_not_cut_a_segment_shorter_than_T_min():
    # The hand lets go 20 frames into the segment and stays in view: closing then would discard the
    # interaction, so the segment waits until it is T_min long.
    d = [10 <= t <= 99 for t in range(120)]
    c = contact_signal(120, (12, 14))
    events, _ = run(d, c, **PAPER, mode="contact", release=10)
    assert [e.kind for e in events] == ["opened", "closed"] and (events[1].start, events[1].end) == (7, 36)
