# Overlay for cameras whose frames blur with their motion (hand-held, dim light, long exposures):
#   artistream run SEQ --config configs/motion_blur.yaml
# Each track is re-aligned with its query patch every second frame, the two compared at equal motion
# blur, and the points a step loses looked for again; the shutter's exposure is estimated online.
# Costs more than the default: front-end median 13.5-22.7 ms a frame on the generated 640x480 hard
# sequences against 12.1-16.3 ms (2026-12-22, a slow day), over issue 4's 15 ms on 3 of 5 (README, Measured).
tracking:
  lk_recover_every: 4         # lost points looked for on frames 2-4 after the last sighting, then every 4th
  lk_anchor_radius: 10        # px: (2r+1)^2 query patches, affine
  lk_blur_exposure: 0.3       # the exposure used until the first estimate
  lk_blur_estimate: true
