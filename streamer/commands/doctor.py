"""`artistream doctor [--config FILE] [key=value ...]`: what this installation can run.

For each optional backend: whether its packages import (the first that fails, with its one-line
reason); for each learned model's checkpoint in the configuration: whether it loads into its network,
key names and shapes checked, by the backend's own loader (on the CPU, so a GPU is not needed to check a
file); where `models.device` resolves to. Every problem comes with the one command or config key that
fixes it.

Exit status: 0 when what the configuration selects works (the shipped defaults are the classical path,
which needs none of the optional packages), 1 when something it selects is broken: a chosen learned
backend whose package or checkpoint is missing or does not load, a checkpoint that is set but does not
load, or a `models.device` that does not exist here. Packages nothing in the configuration selects
(Ray, rosbags, open3d, kiss-icp: chosen by command-line options) are reported, not judged.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import warnings
from dataclasses import dataclass

from streamer.cli import add_config_arguments

COTRACKER_HINT = "pip install 'cotracker @ git+https://github.com/facebookresearch/co-tracker'"


def add_arguments(p) -> None:
    add_config_arguments(p)


@dataclass
class Check:
    """One line of the report."""

    name: str
    ok: bool
    detail: str  # versions, or the one-line reason it failed
    fix: str = ""  # the command or config key that fixes it
    needed: bool = False  # the configuration selects it: a failure is an exit status of 1
    unused: bool = False  # nothing to check (a checkpoint not set that nothing selects)

    @property
    def broken(self) -> bool:
        return self.needed and not self.ok

    @property
    def mark(self) -> str:
        return "BROKEN" if self.broken else "missing" if not self.ok else "-" if self.unused else "ok"


@dataclass(frozen=True)
class Backend:
    name: str
    modules: tuple[str, ...]  # imported in this order; the first that fails is reported
    dists: tuple[str, ...]  # distributions whose versions are shown
    fix: str
    used_by: str


def _one_line(e: BaseException, limit: int = 160) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return f"{type(e).__name__}: {text if len(text) <= limit else text[:limit] + '...'}"


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "(version unknown)"


def backends() -> list[Backend]:
    from estimator.masks_sam import INSTALL_HINT as SAM_HINT

    return [
        Backend("DeepLab hand model", ("torch",), ("torch",), "pip install torch", "hands.detector=deeplab"),
        Backend("MobileSAM", ("torch", "torchvision", "timm", "mobile_sam"),
                ("mobilesam-mirror", "timm", "torchvision"), SAM_HINT, "queries.mask_source=mobilesam"),
        Backend("CoTracker3", ("torch", "cotracker.predictor"), ("cotracker",), COTRACKER_HINT,
                "tracking.backend=cotracker3"),
        Backend("Ray", ("ray",), ("ray",), "pip install 'artistream[ray]'", "evaluate --engine ray"),
        Backend("rosbags", ("rosbags.highlevel",), ("rosbags",), "pip install rosbags", "run/info on a ROS bag"),
        Backend("open3d", ("open3d",), ("open3d",), "pip install open3d (and the system library libusb-1.0)",
                "synth, --poses open3d"),
        Backend("kiss-icp", ("kiss_icp.kiss_icp",), ("kiss-icp",), "pip install kiss-icp", "--poses kiss-icp"),
    ]


def _torchvision_fix() -> str:
    """A torchvision that imports but does not match torch fails on its compiled ops; the fix is the
    release made for this torch (torch 2.N pairs with torchvision 0.(N + 15)), of the same build."""
    try:
        import torch

        major, minor = (int(x) for x in torch.__version__.split("+")[0].split(".")[:2])
    except Exception:
        return "pip install torchvision"
    pair = f"0.{minor + 15}.*" if major == 2 else "*"
    return f"pip install 'torchvision=={pair}' (the build matching torch {torch.__version__}: CPU or the same CUDA)"


def _import(module: str):
    with warnings.catch_warnings():  # import-time notices of third-party packages (timm's) are noise here
        warnings.simplefilter("ignore")
        return importlib.import_module(module)


def check_package(b: Backend, needed: bool) -> Check:
    for module in b.modules:
        try:
            _import(module)
        except Exception as e:  # a broken install fails in many ways: ImportError, RuntimeError, OSError...
            fix = b.fix
            if module == "torchvision" and not isinstance(e, ImportError):
                fix = _torchvision_fix()
            return Check(b.name, False, f"{module}: {_one_line(e)}", fix, needed)
    versions = ", ".join(f"{d} {_version(d)}" for d in b.dists)
    return Check(b.name, True, f"{versions} (for {b.used_by})", needed=needed)


def _in_use(cfg) -> dict[str, bool]:
    return {
        "DeepLab hand model": cfg.hands.detector == "deeplab" or (cfg.hands.detector == "auto"
                                                                  and bool(cfg.hands.checkpoint)),
        "MobileSAM": cfg.queries.mask_source == "mobilesam",
        "CoTracker3": cfg.tracking.backend == "cotracker3",
    }


# -- checkpoints: each backend's own loader -----------------------------------------------------------
def _load_deeplab(cfg, path: str) -> None:
    from estimator.hands.deeplab import DeepLabHands

    DeepLabHands(path, device="cpu").load()


def _load_sam(cfg, path: str) -> None:
    from estimator.masks_sam import SamMasks

    SamMasks(path, device="cpu").load()


def _load_cotracker(cfg, path: str) -> None:
    from estimator.tracking.cotracker import CoTrackerTracker

    CoTrackerTracker(checkpoint=path, window=cfg.tracking.window, step=cfg.tracking.step, device="cpu")


CHECKPOINTS = (  # (backend, config key, loader, what the key wants, the selection that uses it)
    ("DeepLab hand model", "hands.checkpoint", _load_deeplab, "the hand model's hands_checkpoint.ckpt",
     "hands.detector=deeplab"),
    ("MobileSAM", "queries.sam_checkpoint", _load_sam, "MobileSAM's mobile_sam.pt", "queries.mask_source=mobilesam"),
    ("CoTracker3", "tracking.checkpoint", _load_cotracker, "CoTracker3's scaled_online.pth",
     "tracking.backend=cotracker3"),
)


def check_checkpoint(cfg, backend: str, key: str, loader, wants: str, selects: str, needed: bool,
                     package: Check) -> Check:
    section, field = key.split(".")
    path = getattr(getattr(cfg, section), field)
    name = key
    if not path:
        if needed:
            return Check(name, False, f"not set, but {selects} needs it", f"{key}=PATH ({wants})", True)
        return Check(name, True, f"not set ({backend} unused; to use it: {selects} {key}=PATH)", unused=True)
    if not package.ok:
        return Check(name, False, f"{path}: not checked, {backend}'s package does not import", package.fix, True)
    try:
        loader(cfg, path)
    except ImportError as e:  # the backend's module itself is missing from this installation
        return Check(name, False, f"{path}: not checked, the loader is missing ({_one_line(e)})",
                     "reinstall artistream: pip install -e .", True)
    except Exception as e:  # the loaders' own errors name the file and the problem
        return Check(name, False, " ".join(str(e).split()) or _one_line(e), f"{key}=PATH ({wants})", True)
    return Check(name, True, f"{path}: loads, keys and shapes match")


def check_device(cfg, needed: bool) -> Check:
    spec = cfg.models.device
    name = f"models.device={spec}"
    try:
        import torch
    except Exception as e:
        return Check(name, False, f"torch: {_one_line(e)}", "pip install torch", needed)
    from estimator.device import resolve_device

    built = f"CUDA {torch.version.cuda}" if torch.version.cuda else "CPU only"
    about = f"torch {torch.__version__} ({built}), CUDA available: {'yes' if torch.cuda.is_available() else 'no'}"
    try:
        device = resolve_device(spec)
    except Exception as e:
        return Check(name, False, " ".join(str(e).split()), "models.device=cpu (or auto)", needed or spec != "auto")
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        about += f", {torch.cuda.get_device_name(index)}"
    return Check(name, True, f"-> {device}; {about}")


def diagnose(cfg) -> list[tuple[str, list[Check]]]:
    """The report's sections: packages, checkpoints, device."""
    in_use = _in_use(cfg)
    packages = {b.name: check_package(b, in_use.get(b.name, False)) for b in backends()}
    checkpoints = [check_checkpoint(cfg, backend, key, loader, wants, selects, in_use[backend], packages[backend])
                   for backend, key, loader, wants, selects in CHECKPOINTS]
    device = check_device(cfg, any(in_use.values()))
    return [("packages", list(packages.values())), ("checkpoints", checkpoints), ("device", [device])]


def report(sections: list[tuple[str, list[Check]]]) -> list[str]:
    checks = [c for _, cs in sections for c in cs]
    width = max(len(c.name) for c in checks)
    lines = []
    for title, cs in sections:
        lines.append(f"{title}:")
        for c in cs:
            lines.append(f"  {c.name:<{width}}  {c.mark:<7} {c.detail}")
            if c.fix and not c.ok:
                lines.append(f"  {'':<{width}}  {'':<7} fix: {c.fix}")
    broken = [c.name for c in checks if c.broken]
    lines.append(f"broken: {', '.join(broken)}" if broken else "the configured path works")
    return lines


def main(args) -> int:
    from streamer.config import load_config

    cfg = load_config(args.config, args.overrides)
    sections = diagnose(cfg)
    print("\n".join(report(sections)))
    return 1 if any(c.broken for _, cs in sections for c in cs) else 0
