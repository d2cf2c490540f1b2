"""Sinks receive every frame and the estimator's output for it; the Rerun sink and a null sink."""

from __future__ import annotations

from typing import Protocol

from estimator.frame import Frame
from estimator.types import StepOutput
from streamer.sources.base import Source


class Sink(Protocol):
    def start(self, source: Source) -> None:
        """Before the first frame: static content (ground-truth axes and trajectory, layout)."""

    def log(self, frame: Frame, out: StepOutput) -> None:
        """After each processed frame."""

    def warn(self, message: str, frame: int | None = None) -> None:
        """A SPEC §9 warning (skipped frame, missing pose, ...)."""

    def close(self) -> None:
        """Flush and close; called on normal end and on Ctrl-C."""


class NullSink:
    """Discards everything: `--rerun none`."""

    def start(self, source: Source) -> None:
        pass

    def log(self, frame: Frame, out: StepOutput) -> None:
        pass

    def warn(self, message: str, frame: int | None = None) -> None:
        pass

    def close(self) -> None:
        pass
