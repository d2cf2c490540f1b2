"""ArtiStream I/O: sources, playback, pose providers' formats, sinks (Rerun), CLI, evaluation.

As a library, the estimator on frames from your own loop (a camera driver, a ROS callback):

    from streamer import ArtiStream, Frame, load_config
    stream = ArtiStream.from_config(load_config())      # or load_config(["mine.yaml"], ["hands.window=12"])
    out = stream.step(Frame(i, t, rgb, depth_m, K, T_wc))   # per frame; stream.estimate: the live joint
    stream.finish()                                       # at the end; stream.results: one per segment

The names are imported on first use, so `import streamer` stays light (the CLI's `--help`).
"""

__version__ = "0.1.0"

_EXPORTS = {
    "ArtiStream": "estimator.pipeline",
    "Frame": "estimator.frame",
    "ArticulationResult": "estimator.types",
    "JointEstimate": "estimator.types",
    "load_config": "streamer.config",
}
__all__ = [*_EXPORTS, "__version__"]


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'streamer' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value
