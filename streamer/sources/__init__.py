"""Sequence readers. `open_source` picks the reader by the directory's layout."""

from __future__ import annotations

from pathlib import Path

from streamer.errors import InputError
from streamer.sources.base import GroundTruth, GtAxis, GtSegment, Source


def open_source(path: str | Path) -> Source:
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"{path}: sequence directory not found")
    if (path / "rgb.txt").is_file():
        from streamer.sources.tum import TumSequence

        return TumSequence(path)
    from streamer.sources.arti4d import Arti4DSequence

    return Arti4DSequence(path)


__all__ = ["GroundTruth", "GtAxis", "GtSegment", "Source", "open_source"]
