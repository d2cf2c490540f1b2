"""Where the learned models run: `models.device` (auto | cpu | cuda | cuda:N) as a torch device.

torch is imported here only when a learned backend asks, so the classical path never loads it."""

from __future__ import annotations


class DeviceUnavailable(RuntimeError):
    """The configured device does not exist on this machine."""


def resolve_device(spec: str = "auto"):
    """`torch.device` for `spec`: auto → cuda when torch sees a GPU, else cpu; cuda[:N] must exist."""
    import torch

    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(spec)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise DeviceUnavailable(f"models.device={spec}: torch sees no CUDA device (torch {torch.__version__}, "
                                    f"built {'with' if torch.version.cuda else 'without'} CUDA); use models.device=cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise DeviceUnavailable(f"models.device={spec}: only {torch.cuda.device_count()} CUDA device(s)")
    return device


def half_precision(device) -> bool:
    """float16 inference is safe and faster on CUDA; on CPU it is slow or unsupported."""
    return device.type == "cuda"
