"""The learned models' weights: a file read with `torch.load(..., weights_only=True)`, so a checkpoint
cannot run code when it is unpickled, and its keys checked against the network by name.

Each backend passes its config key (`hands.checkpoint`, ...) and its own error type, so a bad file ends
the run with exit status 2 and a message that names the file, the key and what is wrong with it."""

from __future__ import annotations

import pickle
import re
from pathlib import Path


def one_line(e: BaseException, limit: int = 200) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text if len(text) <= limit else text[:limit] + "..."


def few(names: list[str], n: int = 3) -> str:
    return ", ".join(names[:n]) + (f" (and {len(names) - n} more)" if len(names) > n else "")


def read_weights(path: str, key: str, error: type[Exception], expected: str) -> dict:
    """The state dict in the checkpoint at `path`: a plain one, or the one under `state_dict` (PyTorch
    Lightning) or `model`. `key` is the config key that named the file, `expected` the file a user
    should give (in messages); anything else raises `error`."""
    import torch

    where, p = f"{key}: {path}", Path(path)
    if p.is_dir():
        raise error(f"{where}: is a directory; give the checkpoint file ({expected})")
    if not p.exists():
        raise error(f"{where}: no such file; give {expected}")
    if p.stat().st_size == 0:
        raise error(f"{where}: is empty, not a PyTorch checkpoint")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        # torch's message is a page of advice; the line that matters names the offending global.
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(e))
        if found:
            raise error(f"{where}: not a weights-only checkpoint: it holds a pickled {found[1]}, which is not "
                        "loaded (only tensors are)") from None
        found = re.search(r"WeightsUnpickler error: (.+)", str(e))
        raise error(f"{where}: not a PyTorch checkpoint ({found[1] if found else one_line(e)})") from None
    except OSError as e:
        raise error(f"{where}: cannot read ({e.strerror or e})") from None
    except Exception as e:  # torch.load fails on garbage with EOFError, RuntimeError, KeyError, ...
        raise error(f"{where}: not a PyTorch checkpoint ({type(e).__name__}: {one_line(e)})") from None
    for wrapper in ("state_dict", "model"):
        if isinstance(obj, dict) and isinstance(obj.get(wrapper), dict):
            obj = obj[wrapper]
            break
    if not isinstance(obj, dict):
        raise error(f"{where}: holds a {type(obj).__name__}, not a state dict")
    return obj


def _shape(value) -> str:
    shape = getattr(value, "shape", None)
    return str(list(shape)) if shape is not None else f"a {type(value).__name__}"


def key_problems(own: dict, state: dict, prefix: str = "") -> list[str]:
    """What keeps `state` from loading strictly into a network whose state dict is `own`: missing and
    unexpected keys and mismatched shapes, a few of each by name (with the file's key `prefix`)."""
    missing = [k for k in own if k not in state]
    unexpected = [str(k) for k in state if k not in own]
    shapes = [k for k in own if k in state and tuple(getattr(state[k], "shape", ())) != tuple(own[k].shape)]
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing key(s): {few([prefix + k for k in missing])}")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected key(s): {few([prefix + k for k in unexpected])}")
    if shapes:
        shown = [f"{prefix}{k} {_shape(state[k])} (expected {list(own[k].shape)})" for k in shapes]
        problems.append(f"{len(shapes)} shape mismatch(es): {few(shown)}")
    return problems


def load_weights(model, state: dict, path: str, key: str, error: type[Exception], what: str,
                 prefix: str = "") -> None:
    """`state` into `model`, strictly; `error` naming the file and every key that does not fit, when some
    do not (`what` the weights expected, `prefix` the file's key prefix, for the names)."""
    problems = key_problems(model.state_dict(), state, prefix)
    if problems:
        raise error(f"{key}: {path}: not {what}: {'; '.join(problems)}")
    model.load_state_dict(state, strict=True)
