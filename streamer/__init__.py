"""ArtiStream I/O: sources, playback, pose providers' formats, sinks (Rerun), CLI, evaluation."""

__version__ = "0.1.0"
