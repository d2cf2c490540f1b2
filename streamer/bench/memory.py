"""Memory figures: the process's resident set size now and at its peak, and the long sequence the
memory run streams."""

from __future__ import annotations

import os
import re
import resource
import shutil
from pathlib import Path

from streamer.outputs import writing


def rss_mb() -> float:
    """Current resident set size (MB), from /proc."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def peak_rss_mb() -> float:
    """This process's peak resident set size (MB): /proc's VmHWM, the high-water mark of its own memory
    map. Not getrusage's ru_maxrss where /proc has it: Linux carries that across fork and exec, so a
    process spawned by a large one (`artistream bench` holds a sequence's frames) reports its parent's
    peak as its own."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux (bytes on macOS)


_STAMP = re.compile(r"_(\d+)$")


def loop_sequence(src: Path, dst: Path, frames: int) -> Path:
    """A long sequence made by replaying `src` (Arti4D layout) over and over with fresh timestamps:
    the files are hard links, so a 3000-frame sequence costs no disk. Ground truth beyond the poses is
    dropped (it would not loop consistently)."""
    with writing(dst):  # overwrites only a long sequence it made before
        for sub in ("rgb", "depth", "odom"):
            (dst / sub).mkdir(parents=True, exist_ok=True)
        for sub in ("rgb", "depth"):
            shutil.copy(src / sub / "camera_info.txt", dst / sub / "camera_info.txt")
        shutil.copy(src / "azure_tf.json", dst / "azure_tf.json")
        rgb = sorted((src / "rgb").glob("*.jpg"))
        depth = sorted((src / "depth").glob("*.png"))
        odom = (src / "odom" / f"{src.name}.csv").read_text().splitlines()
        header, rows = odom[0], odom[1:]
        t0 = int(_STAMP.search(rgb[0].stem).group(1))
        period = int(_STAMP.search(rgb[1].stem).group(1)) - t0
        out_rows = [header]
        for i in range(frames):
            k = i % len(rgb)
            stamp = t0 + i * period
            os.link(rgb[k], dst / "rgb" / f"{dst.name}_{stamp}.jpg")
            os.link(depth[k], dst / "depth" / f"{dst.name}_{stamp}.png")
            fields = rows[k].split(",")
            out_rows.append(",".join([str(stamp), *fields[1:]]))
        (dst / "odom" / f"{dst.name}.csv").write_text("\n".join(out_rows) + "\n")
    return dst

