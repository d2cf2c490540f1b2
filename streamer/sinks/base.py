"""Sinks receive every frame and the estimator's output for it (`StepOutput`: `front` from the
front-end, `back` from the back-end); the Rerun sink and a null sink."""

from __future__ import annotations

from typing import Protocol

from estimator.frame import Frame
from estimator.types import StepOutput
from streamer.sources.base import Source


class Sink(Protocol):
    # Whether `close` waits for the user (a served viewer stays up until Ctrl-C); the runner clears
    # it after a Ctrl-C, so a second one is not needed to end.
    wait_on_close: bool

    def start(self, source: Source) -> None:
        """Before the first frame: static content (ground-truth axes and trajectory, layout)."""

    def log(self, frame: Frame, out: StepOutput) -> None:
        """After each processed frame."""

    def warn(self, message: str, frame: int | None = None) -> None:
        """A warning about the stream (skipped frame, missing pose, ...)."""

    def close(self) -> None:
        """Flush and close; called on normal end and on Ctrl-C."""


class NullSink:
    """Discards everything: `--rerun none`."""

    wait_on_close = False

    def start(self, source: Source) -> None:
        pass

    def log(self, frame: Frame, out: StepOutput) -> None:
        pass

    def warn(self, message: str, frame: int | None = None) -> None:
        pass

    def close(self) -> None:
        pass
