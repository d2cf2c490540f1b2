# ArtiStream defaults (SPEC §3): the ArtiPoint paper's §4 values and the authors' released configuration.
# Override any key on the command line: `artistream run SEQ hands.window=12 tracking.step=4`.
hands:
  detector: auto        # auto | oracle (ground-truth masks) | skin (classical, CPU)
  window: 6             # w_h
  threshold: 0.5        # tau_h
  dilate_kernel: 5
  min_area: 0.002
  min_reach: 0.2        # hand must reach this far into the image (x shorter side); 0 disables
segments:
  min_frames: 30        # T_min
  max_frames: 90        # T_max
queries:
  mask_source: depth    # depth | mobilesam
  dist_thresh: 0.2      # m
  max_feat_points: 30
  max_queries: 1500
  keyframe_stride: 2
  prompt_points: 25     # 5x5 grid
tracking:
  backend: lk           # lk | cotracker3
  window: 16
  step: 8
  backward: true
  lk_normalize_sigma: 10.0      # px: LK on locally contrast-normalised frames at this scale (0: raw frames)
  lk_win_size: 21               # px: LK window at every pyramid level
  lk_max_level: 3               # pyramid levels above the full image
  lk_iters: 30                  # iterations per level (or until a 0.01 px step)
  lk_recover_every: 1           # a lost point looked for on each of the first N frames, then every N-th
  lk_anchor_radius: 0           # px: re-align each track with its (2r+1)² query patch, affine (0: off; 10 measured)
  lk_anchor_every: 2            # frames between a track's re-alignments
  lk_anchor_sample: 1           # px between the patch's pixels sampled, each direction (1: all; 2 measured)
  lk_blur_exposure: 0.0         # shutter open / frame interval: re-alignments at equal motion blur (0: off)
  lk_blur_estimate: false       # estimate that exposure online from the re-alignments
  checkpoint: ""
filter:
  sigma_reliable: 0.5
  reliable_over: lifetime     # lifetime (first to last sighting; measured better) | segment (paper)
  min_visible: 8
  static_method: metric       # metric (world-frame motion; measured better) | variance2d (paper)
  static_percentile: 80
  static_min_motion: 0.02
  lambda_vel: 0.5
  lambda_jerk: 5.0
  dbscan_eps: 0.1
  dbscan_min_samples: 5
depth:
  min: 0.25
  max: 3.0
graph:
  pose_sigma: 0.1
  point_sigma: 0.1
  twist_sigma: 0.1
  theta_prior_sigma_deg: 25.0
  huber_k: 1.345
  min_revolute_swing_deg: 8.0   # a revolute fit swinging less is typed prismatic (0: BIC alone)
  swing_prior_radius: 1.0       # m: ... but not one whose axis is this close to the tracked points (0: none spared)
  max_revolute_radius: 0.0      # m: a revolute axis farther from the tracked points is typed prismatic (0: no bound)
viz:
  image_every: 1
  depth_every: 5
  points_every: 5
  points_stride: 8
  jpeg_quality: 75
  trail: 10
odometry:
  voxel_size: 0.03
  max_range: 3.0
  min_range: 0.25
  initial_threshold: 0.05
  min_motion_th: 0.002
  pixel_stride: 4
  max_points_per_voxel: 5
  max_iterations: 30
  open3d_moving_threshold: 0.02
  open3d_relocalise: true
  exclude_part_plane: true    # the part's plane region too, not only the hull (README: Poses and odometry)
  open3d_reset_after: 5
