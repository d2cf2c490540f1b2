"""Errors the CLI turns into exit status 2: bad input files or configuration."""


class InputError(ValueError):
    """Malformed or missing input; the message names the file or field and what is wrong."""


class FrameError(InputError):
    """One frame cannot be decoded; the stream skips and counts it unless --strict."""
