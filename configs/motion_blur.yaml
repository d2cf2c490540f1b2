# Tracking for blurred, fast-moving footage: each track is re-aligned with its query patch at equal motion
# blur, the exposure estimated online. Tracks better, costs more (bench front-end median ~11-12 ms a frame
# against ~7-8 ms, in bursts): docs/tracking.md.   Use: artistream run SEQ --config configs/motion_blur.yaml
tracking:
  lk_recover_every: 4         # lost points looked for on frames 2-4 after the last sighting, then every 4th
  lk_anchor_radius: 10        # px: (2r+1)^2 query patches, affine
  lk_blur_exposure: 0.3       # the exposure used until the first estimate
  lk_blur_estimate: true
