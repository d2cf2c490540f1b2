"""The results file of `artistream run --results PATH` (docs/formats.md), written atomically."""

from __future__ import annotations

import json
import math
import os
import secrets
from pathlib import Path

import numpy as np


def _finite(x):
    """JSON has no NaN: unknown numbers are written as null."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_text_atomic(path: str | Path, text: str) -> None:
    """Temp file in the same folder, fsync, rename: a reader never sees a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}")
    # 0o666 less the umask, as open() would make it (mkstemp's 0600 would hide the results from others)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: str | Path, data: dict) -> None:
    """`data` as indented JSON (non-finite numbers as null), written atomically."""
    write_text_atomic(path, json.dumps(_finite(data), indent=2))


def stage_stats(samples: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    return {stage: {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))}
            for stage, v in samples.items() if v}
