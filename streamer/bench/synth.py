"""Throughput of the generator: `artistream bench synth [--frames N] [--size WxH] [--preset P]`.

Prints frames per second of `generate` (rendering, sensor model and writing, end to end) and, as a
yardstick measured in the same process, the time of one bare Open3D ray cast of the same scene at the
same size: on a shared, loaded machine the ratio of the two is the stable figure."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def bare_raycast_ms(size: tuple[int, int], repeats: int = 20) -> float:
    import open3d as o3d

    from streamer.synth.camera import intrinsics
    from streamer.synth.render import Renderer
    from streamer.synth.scene import build_scene

    scene = build_scene("kitchen", 0)
    r = Renderer(scene, intrinsics(*size), size)
    rs, _ = r._scene_for(np.zeros(len(scene.parts)))
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # looking along +y (into the room), level
    T[:3, 3] = [scene.room[0] / 2, 0.5, 1.4]
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        r.K_o3d, o3d.core.Tensor(np.linalg.inv(T)), *size
    )
    rs.cast_rays(rays)
    t = time.perf_counter()
    for _ in range(repeats):
        rs.cast_rays(rays)
    return (time.perf_counter() - t) / repeats * 1e3


def main(argv=None, prog: str | None = None) -> None:
    from streamer.synth import generate

    p = argparse.ArgumentParser(prog=prog, description=__doc__)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--size", default="640x480")
    p.add_argument("--preset", default="easy")
    a = p.parse_args(argv)
    size = tuple(int(v) for v in a.size.split("x"))
    before = bare_raycast_ms(size)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        c = time.process_time()
        generate(Path(tmp) / "bench", preset=a.preset, frames=a.frames, size=size, progress=False)
        wall = time.perf_counter() - t
        cpu = time.process_time() - c
    after = bare_raycast_ms(size)
    ray = 0.5 * (before + after)
    per = wall / a.frames * 1e3
    print(
        f"generate {a.frames} frames {size[0]}x{size[1]} ({a.preset}): {a.frames / wall:.1f} frames/s, "
        f"{per:.0f} ms/frame wall, {cpu / a.frames * 1e3:.0f} ms/frame CPU"
    )
    print(
        f"bare ray cast {size[0]}x{size[1]}: {ray:.1f} ms (before {before:.1f}, after {after:.1f}); "
        f"a frame costs {per / ray:.1f} ray casts"
    )

