"""`estimator.exclusion`: the moving part's plane region grown from the tracked points, so that odometry
ignores all of a door and not only what the queries around the hand covered."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.config import EstimatorConfig
from estimator.exclusion import dominant_plane, exclusion_mask, part_region, plane_region
from estimator.frame import Frame
from estimator.pipeline import ArtiStream
from estimator.types import FrontEndOutput

K = np.array([[100.0, 0.0, 80.0], [0.0, 100.0, 60.0], [0.0, 0.0, 1.0]])
H, W = 120, 160


def plane_depth(n, d) -> np.ndarray:
    """Depth of the plane n·p + d = 0 along every pixel's ray."""
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)
    return -d / (rays @ n)


def door_scene():
    """A door turned 17° about a vertical axis on the left of the view (u < 60), a static panel on
    another plane beside it (60 ≤ u < 90), a wall at 2.5 m beyond."""
    n = np.array([0.3, 0.0, -1.0]) / np.linalg.norm([0.3, 0.0, -1.0])
    n_panel = np.array([-0.4, 0.0, -1.0]) / np.linalg.norm([-0.4, 0.0, -1.0])
    depth = np.full((H, W), 2.5)
    door = np.zeros((H, W), bool)
    door[:, :60] = True
    panel = np.zeros((H, W), bool)
    panel[:, 60:90] = True
    depth[door] = plane_depth(n, -n @ np.array([0.0, 0.0, 1.2]))[door]
    depth[panel] = plane_depth(n_panel, -n_panel @ np.array([0.0, 0.0, 1.6]))[panel]
    return depth.astype(np.float32), door, panel, n


def test_dominant_plane_ignores_points_off_the_plane():
    rng = np.random.default_rng(3)
    n = np.array([0.2, -0.3, -1.0]) / np.linalg.norm([0.2, -0.3, -1.0])
    p = rng.uniform(-0.5, 0.5, (60, 3))
    p -= np.outer(p @ n + 1.0, n)  # onto n·p + 1 = 0
    out = rng.uniform(-1, 1, (30, 3)) + [0, 0, 2.0]
    found = dominant_plane(np.vstack([p, out]))
    assert found is not None
    n_hat, d_hat, inl = found
    assert abs(n_hat @ n) > 1 - 1e-9 and abs(abs(d_hat) - 1.0) < 1e-9
    assert inl[:60].all() and inl[60:].sum() <= 3  # an outlier may fall within the tolerance by chance


def test_no_consensus_no_plane():
    rng = np.random.default_rng(0)
    assert dominant_plane(rng.uniform(-1, 1, (40, 3)) + [0, 0, 2]) is None
    assert dominant_plane(np.zeros((5, 3))) is None  # too few points


@settings(max_examples=40, deadline=None)
@given(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), st.floats(0.5, 2.5), st.integers(0, 2**16))
def test_dominant_plane_recovers_any_plane(ax, ay, dist, seed):
    rng = np.random.default_rng(seed)
    n = np.array([np.sin(ax) * np.cos(ay), np.sin(ay), np.cos(ax) * np.cos(ay)])
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    a, b = rng.uniform(-0.4, 0.4, (2, 25))
    p = dist * n + np.outer(a, e1) + np.outer(b, e2)
    found = dominant_plane(p)
    assert found is not None
    assert abs(found[0] @ n) > 1 - 1e-9 and found[2].all()


def test_the_region_is_the_connected_plane_of_the_seeds():
    depth, door, _, n = door_scene()
    seeds = np.array([[30.0, 50.0], [40.0, 60.0], [35.0, 70.0]])
    region = plane_region(depth, K, n, -n @ np.array([0.0, 0.0, 1.2]), seeds, 0.25, 3.0)
    assert region[door].mean() > 0.97  # all of the door, far from the seeds too
    assert region[~door].mean() < 0.03  # not the panel beside it, nor the wall behind


def test_a_region_that_takes_most_of_the_view_is_left_out():
    # A nearly closed part and the static surfaces coplanar with it: odometry would be left too little.
    n = np.array([0.0, 0.0, -1.0])
    depth = plane_depth(n, 1.5).astype(np.float32)
    depth[:, 100:] = 2.5  # 62.5 % of the view on the plane
    assert not plane_region(depth, K, n, 1.5, np.array([[50.0, 60.0]]), 0.25, 3.0).any()
    depth[:, 90:] = 2.5  # 56 %
    assert plane_region(depth, K, n, 1.5, np.array([[50.0, 60.0]]), 0.25, 3.0)[:, :88].all()  # 4-px blocks


def test_the_mask_grows_from_the_hull_to_the_whole_door():
    depth, door, panel, _ = door_scene()
    hand = np.zeros((H, W), bool)
    hand[55:65, 35:45] = True
    rng = np.random.default_rng(1)
    uv = np.column_stack([rng.uniform(30, 50, 30), rng.uniform(45, 75, 30)])  # queries around the hand
    hull_only = exclusion_mask(hand, uv)
    grown = exclusion_mask(hand, uv, part_region(uv, None, depth, K, 0.25, 3.0))
    assert hull_only[door].mean() < 0.6
    assert grown[door].all()
    assert not grown[:, 100:].any()  # the panel beyond the dilation and the wall stay in


def test_a_static_plane_with_more_tracked_points_does_not_hide_the_part():
    # Before the filters find dynamic tracks, 30 points on the door and 45 on the static panel: both
    # planes are excluded. Once 30 are dynamic (on the door), only the door's.
    depth, door, panel, _ = door_scene()
    rng = np.random.default_rng(2)
    on_door = np.column_stack([rng.uniform(30, 50, 30), rng.uniform(45, 75, 30)])
    on_panel = np.column_stack([rng.uniform(65, 85, 45), rng.uniform(10, 110, 45)])
    uv = np.vstack([on_door, on_panel])
    both = part_region(uv, None, depth, K, 0.25, 3.0)
    assert both[door].mean() > 0.97 and both[panel].mean() > 0.9 and not both[:, 95:].any()  # 4-px blocks
    door_only = part_region(uv, np.r_[np.ones(30, bool), np.zeros(45, bool)], depth, K, 0.25, 3.0)
    assert door_only[door].mean() > 0.97 and door_only[panel].mean() < 0.03
    assert part_region(uv[:5], None, depth, K, 0.25, 3.0) is None  # too few points for a plane


def test_the_pipeline_grows_the_mask_and_keeps_the_region_a_few_frames():
    depth, door, panel, _ = door_scene()
    hand = np.zeros((H, W), bool)
    hand[55:65, 35:45] = True
    uv = np.array([[30.0 + 3 * (i % 6), 50.0 + 4 * (i // 6)] for i in range(30)], np.float32)
    s = ArtiStream(EstimatorConfig(), frontend=None)  # exclusion_mask reads only the last output and frame

    def after(frame, uv, segment=0):
        s._last = FrontEndOutput(frame=frame, timestamp=0.0, hand_mask=hand, tracks_uv=uv, segment_id=segment,
                                 tracks_dynamic=np.zeros(len(uv), bool))
        s._last_frame = Frame(frame, 0.0, np.zeros((H, W, 3), np.uint8), depth, K, None, hand)
        return s

    assert after(0, uv).exclusion_mask(grow=True)[door].all()
    assert after(0, uv).exclusion_mask()[door].mean() < 0.6  # grow=False: the hull alone
    # Tracks lost for a frame or two (too few for a plane): the last region stays, within the segment.
    assert after(2, uv[:2]).exclusion_mask(grow=True)[door].all()
    assert after(3, uv[:2], segment=1).exclusion_mask(grow=True)[door].mean() < 0.6
    after(10, uv).exclusion_mask(grow=True)
    assert after(14, uv[:2]).exclusion_mask(grow=True)[door].mean() < 0.6  # older than REGION_MEMORY frames
    full, core = after(15, uv).exclusion_masks(grow=True)
    assert full[door].all() and core[door].mean() < 0.6 and not (core & ~full).any()
