"""Configuration loading: `configs/default.yaml`, `--config FILE` overlays and dotted `key=value`
overrides (as Hydra users expect), validated against the typed schema before any data is read.

The repository's `configs/` folder is shipped as the package data `streamer.configs` (pyproject.toml
maps the package onto the folder), so the defaults are found in an installed wheel as in a checkout."""

from __future__ import annotations

import dataclasses
import difflib
import re
import typing
from dataclasses import dataclass, field
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from estimator.config import EstimatorConfig, _f
from streamer.errors import InputError
from streamer.formats import parse_yaml, read_text


def shipped_configs() -> Traversable:
    """The folder of the shipped YAML configs: the package data `streamer.configs` when installed from
    a wheel; the repository's `configs/` in a source checkout or an editable install (the editable
    finder maps the package onto the folder but cannot import a folder without `__init__.py`)."""
    try:
        return resources.files("streamer.configs")
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "configs"


DEFAULT_CONFIG = shipped_configs() / "default.yaml"


@dataclass
class VizConfig:
    image_every: int = _f(1, min=1, help="log the RGB image every N frames")
    depth_every: int = _f(5, min=0, help="log the depth image every N frames (0: never)")
    points_every: int = _f(5, min=0, help="log the coloured point cloud every N frames (0: never)")
    points_stride: int = _f(8, min=1, help="pixel stride of the logged point cloud")
    jpeg_quality: int = _f(75, min=1, max=100, help="RGB compression")
    trail: int = _f(10, min=0, help="frames of 2-D/3-D track trails")
    scene_mesh: bool = _f(True, help="show the sequence's compressed_mesh.ply (else compressed_point_cloud.ply), "
                          "when it has one, as the static world")


@dataclass
class OdometryConfig:
    voxel_size: float = _f(0.03, min=0.0, help="m: KISS-ICP map voxel (3 cm: real-time; 2 cm is 2-3x the cost)")
    max_range: float = _f(3.0, min=0.0, help="m: odometry max range (depth noise grows with z²)")
    min_range: float = _f(0.25, min=0.0, help="m: KISS-ICP min range")
    initial_threshold: float = _f(0.05, min=0.0, help="m: KISS-ICP adaptive threshold start")
    min_motion_th: float = _f(0.002, min=0.0, help="m: KISS-ICP minimum motion")
    pixel_stride: int = _f(4, min=1, help="depth subsampling for odometry")
    max_points_per_voxel: int = _f(5, min=1, help="KISS-ICP map points per voxel (dense RGB-D: few)")
    max_iterations: int = _f(30, min=1, help="KISS-ICP ICP iterations per frame")
    open3d_moving_threshold: float = _f(0.02, min=0.0, help="m: Open3D static-scene check while a part is "
                                        "operated (0: off; off loses less on hard sequences, drags on easy ones)")
    open3d_relocalise: bool = _f(True, help="Open3D: sparse ORB + PnP poses when the dense alignment fails")
    exclude_part_plane: bool = _f(True, help="odometry also ignores the moving part's plane region, not only "
                                  "the hull of its tracked points (estimator.exclusion; off: the hull alone, "
                                  "which a large part drags, see the README)")
    open3d_reset_after: int = _f(5, min=0, help="Open3D: frames without a pose before a new map starts "
                                 "(0: never; stay unknown until a kept keyframe is matched)")


@dataclass
class Config(EstimatorConfig):
    viz: VizConfig = field(default_factory=VizConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)


class ConfigError(ValueError):
    """A bad configuration: the message names the file or key and what is valid."""


def _sections(obj) -> dict[str, Any]:
    return {f.name: f for f in dataclasses.fields(obj)}


def all_keys(cfg: Any = None, prefix: str = "") -> list[str]:
    cfg = cfg if cfg is not None else Config()
    keys = []
    for name in _sections(cfg):
        value = getattr(cfg, name)
        if dataclasses.is_dataclass(value):
            keys += all_keys(value, f"{prefix}{name}.")
        else:
            keys.append(prefix + name)
    return keys


def _unknown(key: str, valid: list[str], where: str) -> ConfigError:
    near = difflib.get_close_matches(key, valid, n=3, cutoff=0.6)
    hint = f"; did you mean {' or '.join(repr(n) for n in near)}?" if near else ""
    return ConfigError(f"{where}unknown config key '{key}'{hint}")


def _coerce(key: str, value: Any, typ: type, meta: dict, where: str) -> Any:
    """Convert `value` (YAML-typed or a command-line string) to `typ` and check the field's rules."""
    bad = f"{where}{key}: "
    if typ is bool:
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            value = value.lower() in ("true", "1", "yes")
        if not isinstance(value, bool):
            raise ConfigError(f"{bad}expected true or false, got {value!r}")
    elif typ in (int, float):
        try:
            if isinstance(value, bool):
                raise ValueError
            number = typ(value) if not isinstance(value, str) else typ(float(value) if typ is float else value)
            if typ is int and isinstance(value, float) and not value.is_integer():
                raise ValueError
        except (TypeError, ValueError, OverflowError):
            raise ConfigError(f"{bad}expected {'an integer' if typ is int else 'a number'}, got {value!r}") from None
        if number != number:  # NaN
            raise ConfigError(f"{bad}expected a number, got NaN")
        value = number
        if "min" in meta and value < meta["min"]:
            raise ConfigError(f"{bad}{value} is below the minimum {meta['min']}")
        if "max" in meta and value > meta["max"]:
            raise ConfigError(f"{bad}{value} is above the maximum {meta['max']}")
    elif typ is str:
        value = "" if value is None else str(value)
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(f"{bad}{value!r} is not one of {', '.join(meta['choices'])}")
    if "pattern" in meta and not re.fullmatch(meta["pattern"], value):
        raise ConfigError(f"{bad}{value!r} is not {meta['means']}")
    return value


def _set(cfg: Any, key: str, value: Any, where: str) -> None:
    *path, leaf = key.split(".")
    node = cfg
    for part in path:
        if part not in _sections(node) or not dataclasses.is_dataclass(getattr(node, part)):
            raise _unknown(key, all_keys(), where)
        node = getattr(node, part)
    fields = _sections(node)
    if leaf not in fields or dataclasses.is_dataclass(getattr(node, leaf)):
        raise _unknown(key, all_keys(), where)
    typ = typing.get_type_hints(type(node))[leaf]
    setattr(node, leaf, _coerce(key, value, typ, dict(fields[leaf].metadata), where))


def _flatten(tree: Any, prefix: str = "", levels: int = 2) -> dict[str, Any]:
    """{section: {key: value}} → {"section.key": value}. Mappings nested deeper than the schema's
    `levels` stay values: YAML aliases can make a mapping contain itself."""
    if not isinstance(tree, dict):
        return {prefix.rstrip("."): tree}
    out = {}
    for k, v in tree.items():
        nested = isinstance(v, dict) and levels > 1
        out.update(_flatten(v, f"{prefix}{k}.", levels - 1) if nested else {f"{prefix}{k}": v})
    return out


def _check(cfg: Config) -> None:
    """Rules that tie two keys together."""
    if cfg.segments.max_frames < cfg.segments.min_frames:
        raise ConfigError("segments.max_frames must be >= segments.min_frames")
    if cfg.tracking.step > cfg.tracking.window:
        raise ConfigError("tracking.step must be <= tracking.window")
    if cfg.depth.max <= cfg.depth.min:
        raise ConfigError("depth.max must be > depth.min")


def _config_file(name: str | Path) -> Path | Traversable:
    """A `--config` value: a path, or the bare name of a shipped config (`motion_blur`,
    `motion_blur.yaml`) when no such file exists where the command runs."""
    path = Path(name)
    if "\0" in str(path) or path.exists() or path.parent != Path("."):
        return path
    shipped = shipped_configs() / (path.name if path.suffix == ".yaml" else f"{path.name}.yaml")
    return shipped if shipped.is_file() else path


def _shipped_hint(path: Path | Traversable) -> str:
    """For a bare name that is neither a file nor a shipped config: the names that would do."""
    if not isinstance(path, Path) or path.parent != Path(".") or path.exists():
        return ""
    names = sorted(f.name.removesuffix(".yaml") for f in shipped_configs().iterdir() if f.name.endswith(".yaml"))
    return f"; shipped configs: {', '.join(names)}" if names else ""


def load_config(files: list[str | Path] = (), overrides: list[str] = ()) -> Config:
    """Defaults, then each YAML file (or shipped config's name) in order, then `key=value` overrides;
    raises ConfigError."""
    cfg = Config()
    for path in [DEFAULT_CONFIG, *map(_config_file, files)]:
        try:
            text = read_text(path, "config file")
        except InputError as e:
            raise ConfigError(f"{e}{_shipped_hint(path)}") from None
        try:
            tree = parse_yaml(text, path) or {}
        except InputError as e:
            raise ConfigError(str(e)) from None
        if not isinstance(tree, dict):
            raise ConfigError(f"{path}: expected a mapping of sections, got {type(tree).__name__}")
        for key, value in _flatten(tree).items():
            _set(cfg, key, value, f"{path}: ")
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"override '{item}': expected key=value, e.g. hands.window=12")
        try:
            parsed = parse_yaml(value, f"override '{item}'") if value.strip() else ""
        except InputError as e:
            raise ConfigError(str(e)) from None
        _set(cfg, key.strip(), parsed, "")
    _check(cfg)
    return cfg


def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)
