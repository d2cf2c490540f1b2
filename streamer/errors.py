"""Errors the CLI turns into exit status 2: bad input files or configuration."""


class InputError(ValueError):
    """Malformed or missing input; the message names the file or field and what is wrong."""


class FrameError(InputError):
    """One frame cannot be used; the stream skips and counts it (by `kind`) unless --strict.

    kind: "corrupt" (a file that does not decode, or decodes damaged or at the wrong size) or
    "missing" (a file the frame needs is not there, e.g. its depth image)."""

    def __init__(self, message: str, kind: str = "corrupt"):
        super().__init__(message)
        self.kind = kind
