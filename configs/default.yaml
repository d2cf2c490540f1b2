# ArtiStream defaults: the ArtiPoint paper's values and the authors' released configuration.
# Overlay files with --config FILE; override any key on the command line:
#   artistream run SEQ hands.window=12 tracking.step=4
# Typed schema with each key's rules: estimator/config.py (estimator), streamer/config.py (viz, odometry).
hands:
  detector: auto        # auto (oracle with hand masks, else deeplab with a checkpoint, else skin) | oracle | skin | deeplab
  checkpoint: ""        # DeepLabV3 hand-segmentation checkpoint (.ckpt or state dict) for detector deeplab
  cpu_stride: 5         # on CPU the hand model runs on every N-th frame, its mask held in between (CUDA: every frame)
  window: 6             # w_h: frames in the moving average of the hand signal d_t
  threshold: 0.5        # tau_h: a segment is open while the average is >= this
  dilate_kernel: 5      # px: dilation of the hand mask before its pixels are excluded
  min_area: 0.002       # fraction of the image a hand mask must cover for d_t = 1
  min_reach: 0.2        # hand must reach this far into the image (x shorter side); 0 disables
segments:
  min_frames: 30        # T_min: shorter segments are discarded
  max_frames: 90        # T_max: longer segments are discarded (as soon as they exceed it)
  mode: contact         # paper: the hand's visibility | contact: also split where the hand lets go and stays
  release: 20           # contact: frames without contact after which a segment closes
queries:
  mask_source: depth    # object masks near the hand: depth | mobilesam
  dist_thresh: 0.2      # m: object pixels lie within this depth of the hand
  max_feat_points: 30   # Shi-Tomasi corners per object mask and keyframe
  max_queries: 1500     # query points per segment
  keyframe_stride: 2    # frames between query keyframes
  prompt_points: 25     # 5x5 grid
  sam_checkpoint: ""    # MobileSAM checkpoint (mobile_sam.pt) for mask_source mobilesam
tracking:
  backend: lk           # lk | cotracker3
  window: 16            # frames per online chunk
  step: 8               # frames between chunk updates
  backward: true        # track late queries backwards to the segment start
  lk_normalize_sigma: 10.0      # px: LK on locally contrast-normalised frames at this scale (0: raw frames)
  lk_win_size: 21               # px: LK window at every pyramid level
  lk_max_level: 3               # pyramid levels above the full image
  lk_iters: 30                  # iterations per level (or until a 0.01 px step)
  lk_recover_every: 1           # a lost point looked for on each of the first N frames, then every N-th
  lk_anchor_radius: 0           # px: re-align each track with its (2r+1)² query patch, affine (0: off)
  lk_anchor_every: 2            # frames between a track's re-alignments
  lk_anchor_sample: 1           # px between the patch's pixels sampled, each direction (1: all)
  lk_blur_exposure: 0.0         # shutter open / frame interval: re-alignments at equal motion blur (0: off)
  lk_blur_estimate: false       # estimate that exposure online from the re-alignments
  checkpoint: ""                # CoTracker3 online checkpoint (.pth) for backend cotracker3
filter:
  sigma_reliable: 0.5         # a track occluded in more than this fraction of its frames is dropped
  reliable_over: lifetime     # frames counted: lifetime (first to last sighting; measured better) | segment (paper)
  min_visible: 8              # frames a track must be visible in 3-D to be kept
  static_method: metric       # metric (world-frame motion; measured better) | variance2d (paper)
  static_percentile: 80       # variance2d: tracks below this percentile of 2-D variance are static
  static_min_motion: 0.02     # m: metric: a dynamic track moves at least this far in the world
  lambda_vel: 0.0             # smoothing: velocity weight (the paper's 0.5 holds back fast motion; measured worse)
  lambda_jerk: 5.0            # smoothing: jerk weight
  dbscan_eps: 0.1             # m: DBSCAN neighbourhood radius
  dbscan_min_samples: 5       # DBSCAN core-point size
depth:
  min: 0.25             # m: nearer depth is invalid
  max: 3.0              # m: farther depth is invalid
graph:
  point_sigma: 0.1              # m: largest point noise of the pose summaries
  twist_sigma: 0.1              # prior on the joint's line frame / direction (regularises short motions)
  theta_prior_sigma_deg: 25.0   # deg: prior on each frame's theta about its initial value
  huber_k: 1.345                # Huber threshold of the robust point fits
  min_revolute_swing_deg: 8.0   # a revolute fit swinging less is typed prismatic (0: BIC alone)
  swing_prior_radius: 1.0       # m: ... but not one whose axis is this close to the tracked points, unless the hand's grasp tells (0: none spared)
  max_revolute_radius: 1.5      # m: a revolute fit with its axis further than this from the tracked points is prismatic (0: no limit)
  min_tracks: 4                 # tracks a frame needs for its pose summary (3 fix a pose, 4 leave a residual)
  min_frames: 5                 # frames with a pose summary before a first estimate (and for a final one)
  min_motion: 0.005             # m: RMS motion of the part's points before a joint is estimated
  hand_cue: true                # a segment whose tracks give no joint gets the one the hand traces while it grasps
fusion:
  max_angle_deg: 15.0           # deg: a result joins an object of its type whose axis is this close in direction
  max_dist: 0.10                # m: ... and whose axis line passes this close (revolute)
  max_dist_prismatic: 0.30      # m: ... (prismatic: a line placed only by the part's points)
viz:
  image_every: 1        # log the RGB image every N frames
  depth_every: 5        # log the depth image every N frames (0: never)
  points_every: 5       # log the coloured point cloud every N frames (0: never)
  points_stride: 8      # px: pixel stride of the logged point cloud
  jpeg_quality: 75      # RGB compression
  trail: 10             # frames of 2-D / 3-D track trails
  scene_mesh: true      # show the sequence's compressed_mesh.ply (or compressed_point_cloud.ply) as the static world
odometry:
  voxel_size: 0.03              # m: KISS-ICP map voxel
  max_range: 3.0                # m: odometry max range (depth noise grows with z²)
  min_range: 0.25               # m: KISS-ICP min range
  initial_threshold: 0.05       # m: KISS-ICP adaptive threshold start
  min_motion_th: 0.002          # m: KISS-ICP minimum motion
  pixel_stride: 4               # depth subsampling for odometry
  max_points_per_voxel: 5       # KISS-ICP map points per voxel
  max_iterations: 30            # KISS-ICP ICP iterations per frame
  open3d_moving_threshold: 0.02 # m: Open3D static-scene check while a part is operated (0: off)
  open3d_relocalise: true       # Open3D: sparse ORB + PnP poses when the dense alignment fails
  exclude_part_plane: true      # odometry also ignores the part's plane region, not only the hull (docs/odometry.md)
  open3d_reset_after: 5         # Open3D: frames without a pose before a new map starts (0: never)
models:
  device: auto                  # learned models: auto (CUDA when there is one) | cpu | cuda | cuda:N
