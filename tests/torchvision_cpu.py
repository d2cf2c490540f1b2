"""Import `mobile_sam` on a test machine whose torchvision does not match its CPU torch.

The package index this project's machines use ships torchvision as a CUDA build; next to the CPU torch
its import fails while it registers fake (meta) kernels for its compiled ops ("operator torchvision::nms
does not exist"). MobileSAM needs only torchvision's Python parts (an image resize), so for the tests
the registration is skipped: while torchvision is imported, `torch.library.register_fake` (and the
older `impl_abstract`) become decorators that return their function unchanged; afterwards the originals
are restored. This is a limitation of this machine, not of the product: `artistream` itself reports
a torchvision that does not import as an error naming the extra `artistream[mobilesam]`.
"""

from __future__ import annotations

import contextlib
import importlib
import sys
import warnings


def _passthrough(*args, **kwargs):
    def decorate(fn):
        return fn

    return decorate


def import_mobile_sam():
    """(the `mobile_sam` module, "") imported plainly or with the workaround; (None, the reasons) if
    neither works."""
    with warnings.catch_warnings():  # timm's deprecation and registry notices, as the product silences them
        warnings.simplefilter("ignore", FutureWarning)
        warnings.filterwarnings("ignore", message="Overwriting tiny_vit", category=UserWarning)
        return _import("mobile_sam")


def _import(module: str):
    try:
        return importlib.import_module(module), ""
    except Exception as e:
        first = f"{type(e).__name__}: {e}"
    for name in [n for n in sys.modules if n.split(".")[0] in ("torchvision", "mobile_sam")]:
        del sys.modules[name]  # half-imported modules from the failed attempt
    import torch

    saved = {n: getattr(torch.library, n) for n in ("register_fake", "impl_abstract") if hasattr(torch.library, n)}
    try:
        for n in saved:
            setattr(torch.library, n, _passthrough)
        return importlib.import_module(module), ""
    except Exception as e:
        return None, f"{first}; with the register_fake workaround: {type(e).__name__}: {e}"
    finally:
        for n, fn in saved.items():
            setattr(torch.library, n, fn)


@contextlib.contextmanager
def mobile_sam_imported():
    """`import_mobile_sam()`'s answer; afterwards the modules it imported are forgotten, so later tests
    see this machine's torchvision as it is (a product check that it does not import stays true)."""
    with _forgetting():
        yield import_mobile_sam()


@contextlib.contextmanager
def torchvision_imported(module: str = "torchvision"):
    """(`module` of torchvision, "") or (None, why), as `mobile_sam_imported`, for torchvision itself."""
    with _forgetting():
        yield _import(module)


@contextlib.contextmanager
def _forgetting():
    before = set(sys.modules)
    try:
        yield
    finally:
        for name in set(sys.modules) - before:
            if name.split(".")[0] in ("mobile_sam", "torchvision", "timm"):
                del sys.modules[name]
