# Overlay for cameras whose frames blur with their motion (hand-held, dim light, long exposures):
#   artistream run SEQ --config configs/motion_blur.yaml
# Each track is re-aligned with its query patch every second frame, the two compared at equal motion
# blur, and the points a step loses looked for again; the shutter's exposure is estimated online.
# Costs more than the default: front-end median 12.0 ms a frame on the bench's 640x480 hard sequence
# against 7.2 ms, 7.2-16.2 ms on the five generated hard sequences against 5.1-11.4 ms (2026-12-22).
# Its mean frame is twice the default's: chunk updates and exposure-scoring frames take 50-280 ms, and
# realtime playback at 15 Hz drops some frames (README, Measured).
tracking:
  lk_recover_every: 4         # lost points looked for on frames 2-4 after the last sighting, then every 4th
  lk_anchor_radius: 10        # px: (2r+1)^2 query patches, affine
  lk_blur_exposure: 0.3       # the exposure used until the first estimate
  lk_blur_estimate: true
