"""The default Rerun layout: what a newcomer sees when the viewer opens.

Left, the world: camera frustum with its image, the coloured depth cloud, the tracked 3-D points, the
camera path and every articulation (estimated axis, part frames along θ, ground truth). Right, the
camera view with the overlays (hand mask, 2-D tracks coloured dynamic vs static), and below it the
curves: the hand signal that opens segments, the convergence of the estimate, per-stage timing, and
the event log.
"""

from __future__ import annotations

# Entity paths, shared by the sink and the layout (and by the tests that read recordings back).
WORLD = "world"
CAMERA = "world/camera"
RGB = "world/camera/rgb"
DEPTH = "world/camera/depth"
HAND = "world/camera/hand"
TRACKS_2D = "world/camera/tracks"
TRAILS_2D = "world/camera/trails"
CLOUD = "world/cloud"
SCENE = "world/scene"
TRACKS_3D = "world/tracks/points"
TRAILS_3D = "world/tracks/trails"
TRAJECTORY_GT = "world/trajectory/gt"
TRAJECTORY_EST = "world/trajectory/estimate"
ARTICULATIONS = "world/articulations"
PLOTS_HAND = "plots/hand"
PLOTS_SEGMENTS = "plots/segments"
PLOTS_TRACKS = "plots/tracks"
PLOTS_ESTIMATE = "plots/estimate"
PLOTS_TIMING = "plots/timing"
EVENTS = "log/events"


def default_blueprint():
    """The layout as a `rerun.blueprint.Blueprint` (rerun is imported here, not at module import)."""
    import rerun.blueprint as rrb

    world = rrb.Spatial3DView(
        origin=WORLD,
        name="World",
        # The depth image would be back-projected a second time next to the coloured cloud.
        contents=["+ $origin/**", f"- {DEPTH}"],
    )
    camera = rrb.Spatial2DView(
        origin=CAMERA,
        name="Camera",
        contents=["+ $origin/**", f"- {DEPTH}"],
    )
    depth = rrb.Spatial2DView(origin=CAMERA, name="Depth", contents=[DEPTH])
    hand = rrb.TimeSeriesView(origin=PLOTS_HAND, name="Hand signal (d_t, average, τ_h, contact c_t)")
    angles = rrb.TimeSeriesView(
        origin=PLOTS_ESTIMATE,
        name="Estimate: axis change, σ, θ_err (deg)",
        contents=[
            f"{PLOTS_ESTIMATE}/axis_change_deg",
            f"{PLOTS_ESTIMATE}/sigma_deg",
            f"{PLOTS_ESTIMATE}/theta_err_deg",
        ],
    )
    distance = rrb.TimeSeriesView(
        origin=PLOTS_ESTIMATE, name="Estimate: axis distance d (m)", contents=[f"{PLOTS_ESTIMATE}/d_m"]
    )
    segments = rrb.TimeSeriesView(origin=PLOTS_SEGMENTS, name="Segments (estimated vs ground truth)")
    tracks = rrb.TimeSeriesView(origin=PLOTS_TRACKS, name="Tracks")
    timing = rrb.TimeSeriesView(origin=PLOTS_TIMING, name="Timing per stage (ms)")
    events = rrb.TextLogView(origin="log", name="Events")

    return rrb.Blueprint(
        rrb.Horizontal(
            world,
            rrb.Vertical(
                rrb.Tabs(camera, depth, name="Camera"),
                rrb.Horizontal(hand, rrb.Tabs(angles, distance, name="Convergence")),
                rrb.Horizontal(
                    rrb.Tabs(segments, tracks, timing, name="Curves"),
                    events,
                ),
                row_shares=[5, 3, 3],
            ),
            column_shares=[3, 2],
        ),
        # Screen space goes to the data; the time panel shrinks to its play bar
        # (still scrubbable along `frame`; expand it for the entity streams).
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="frame", fps=15.0),
    )
