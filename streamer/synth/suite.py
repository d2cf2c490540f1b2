"""The evaluation suite: a fixed set of generated sequences that every accuracy figure is measured on.

The rule: every scene style × both presets × the seeds `SUITE_SEEDS` (100–102), 600 frames at 640×480
and 15 fps. Seeds below 100 are development seeds (tests, the bench, the demo and any tuning); the
suite's seeds are never used to choose a parameter. Generation is deterministic, so the suite written
on any machine is the same data. The layout is `OUT/SCENE/SCENE_PRESET_SEED/`, so `evaluate` reports
per scene, and `OUT/suite.json` records the rule and the sequences.
"""

from __future__ import annotations

import json
import logging
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import yaml
from tqdm import tqdm

from . import PRESETS
from .scene import STYLES

log = logging.getLogger("streamer.synth")

SUITE_SEEDS = (100, 101, 102)
SUITE_FRAMES = 600
SUITE_SIZE = (640, 480)
SUITE_FPS = 15.0


@dataclass(frozen=True)
class SuiteSequence:
    scene: str
    preset: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.scene}_{self.preset}_{self.seed}"

    def path(self, root: Path) -> Path:
        return root / self.scene / self.name


def suite_sequences(seeds: int | None = None) -> list[SuiteSequence]:
    """The suite's sequences in a fixed order; `seeds` keeps the first few seeds of each cell (the
    reduced variant the tests run)."""
    chosen = SUITE_SEEDS[:seeds] if seeds else SUITE_SEEDS
    return [SuiteSequence(s, p, seed) for s in STYLES for p in PRESETS for seed in chosen]


def _is_complete(path: Path, want: dict) -> bool:
    """A sequence written earlier with the same parameters, to the end (metadata.yaml is written last)."""
    meta = path / "metadata.yaml"
    if not meta.is_file():
        return False
    try:
        have = yaml.safe_load(meta.read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(have, dict) and all(have.get(k) == v for k, v in want.items())


def _generate(item: SuiteSequence, root: Path, frames: int, size: tuple[int, int]) -> str:
    from . import generate

    generate(item.path(root), scene=item.scene, preset=item.preset, seed=item.seed, frames=frames,
             size=size, fps=SUITE_FPS, progress=False)
    return item.name


def write_suite(root: Path, frames: int = SUITE_FRAMES, size: tuple[int, int] = SUITE_SIZE,
                seeds: int | None = None, workers: int = 1, progress: bool = True) -> list[Path]:
    """Write the suite under `root`, skipping sequences already there with the same parameters."""
    root = Path(root)
    items = suite_sequences(seeds)
    todo = []
    for item in items:
        want = {"scene": item.scene, "preset": item.preset, "seed": item.seed, "frames": frames,
                "size": [int(size[0]), int(size[1])], "fps": SUITE_FPS}
        if _is_complete(item.path(root), want):
            log.info("%s: already written, kept", item.name)
        else:
            todo.append(item)
    root.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(todo), unit="seq", desc="suite", disable=None if progress else True)
    if workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(workers) as pool:
            for _ in pool.map(_generate, todo, [root] * len(todo), [frames] * len(todo), [size] * len(todo)):
                bar.update(1)
    else:
        for item in todo:
            _generate(item, root, frames, size)
            bar.update(1)
    bar.close()
    manifest = {
        "rule": "every scene x preset x seed; seeds 100-102 are kept out of tuning",
        "scenes": list(STYLES), "presets": list(PRESETS),
        "seeds": list(SUITE_SEEDS[:seeds] if seeds else SUITE_SEEDS),
        "frames": frames, "size": [int(size[0]), int(size[1])], "fps": SUITE_FPS,
        "sequences": [{**asdict(i), "path": str(i.path(Path(".")))} for i in items],
    }
    (root / "suite.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return [i.path(root) for i in items]
