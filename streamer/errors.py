"""Errors the CLI turns into exit status 2: bad input files or configuration; and `interruption`, the
Ctrl-C or SIGTERM behind an exception."""


class InputError(ValueError):
    """Malformed or missing input; the message names the file or field and what is wrong."""


class FrameError(InputError):
    """One frame cannot be used; the stream skips and counts it (by `kind`) unless --strict.

    kind: "corrupt" (a file that does not decode, or decodes damaged or at the wrong size) or
    "missing" (a file the frame needs is not there, e.g. its depth image)."""

    def __init__(self, message: str, kind: str = "corrupt"):
        super().__init__(message)
        self.kind = kind


def interruption(e: BaseException | None) -> KeyboardInterrupt | None:
    """The Ctrl-C or SIGTERM behind `e`: `e` itself, or the cause of the ImportError it becomes when it
    arrives while a C extension initialises (pybind11 reports "initialization failed"); None if neither."""
    while e is not None and not isinstance(e, KeyboardInterrupt):
        e = e.__cause__ if isinstance(e, ImportError) else None
    return e
