"""Maps: tracking that restarts after losing it, and joins the old world when it comes back.

Why: a transit fast and blurred enough that no frame overlaps the last tracked one, or a static-scene
check whose reference went stale, loses track in a place not seen before, and the camera may never
come back close enough to a kept keyframe; staying unknown until then left large parts of the hard
sequences without a pose. So after `reset_after` frames without one, the next frame with depth that
still re-acquires nothing (the last frame, the keyframe, kept keyframes) starts tracking again as a new
map: anchored where the camera was last seen (a guess, off by the unknown motion while lost), its poses
tagged with a new map id (`PoseEstimate.map`). Poses of one map are consistent with each other, not
with those of another map. While in such a map, `join_keyframes` kept keyframes of older maps a frame
are tried as places seen before (relocalised to as any kept keyframe); when one matches, the current
map is re-expressed in that older map's frame, and its id is resumed (a join). Downstream, the map id
keeps a segment from mixing worlds (`streamer.commands.run`) and evaluation registers each map on its
own.
"""

from __future__ import annotations

import numpy as np

from estimator.geometry import se3_inv
from streamer.poses.open3d.alignment import View
from streamer.poses.open3d.config import Open3dOdometryConfig
from streamer.poses.open3d.keyframes import KeyframeStore
from streamer.poses.open3d.relocalisation import Relocaliser


class Maps:
    """The current map's id (`current`; 0: the first map, anchored at the world's anchor), and how many
    maps were started after losing track (`resets`) and joined back (`joins`)."""

    def __init__(self, cfg: Open3dOdometryConfig, relocaliser: Relocaliser, store: KeyframeStore):
        self.relocaliser, self.store = relocaliser, store
        self.reset_after = int(cfg.reset_after)
        self.join_keyframes = int(cfg.join_keyframes)
        self.current = 0
        self.resets = 0
        self.joins = 0
        self._cursor = 0  # the next older-map keyframe to try (round robin)

    def lost_for_good(self, lost: int) -> bool:
        """After `lost` frames without a pose, does a frame that re-acquires nothing start a new map?"""
        return bool(self.reset_after) and lost >= self.reset_after

    def start_new(self) -> int:
        self.resets += 1
        self.current = self.resets
        return self.current

    def join(self, cur: View, T_w_c: np.ndarray) -> np.ndarray | None:
        """While in a map started after losing track, try `join_keyframes` kept keyframes of older maps
        (round robin): when `cur` (at T_w_c in the current map) relocalises to one, the current map and
        its kept keyframes are re-expressed in that older map's frame and tracking goes on there.
        Returns that re-expression C (current map's frame → the older map's), or None."""
        older = [k for k in self.store.kept if k[2] < self.current]
        for i in range(min(self.join_keyframes, len(older))):
            view, T_w_k, m = older[(self._cursor + i) % len(older)]
            found = self.relocaliser.relocalise_to(cur, view, unchanged=True)
            if found is None:
                continue
            C = T_w_k @ found[0] @ se3_inv(T_w_c)
            self.store.reexpress(self.current, C, into=m)
            self.current = m
            self.joins += 1
            return C
        self._cursor += self.join_keyframes
        return None
