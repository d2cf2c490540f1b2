"""What a command writes, made safe by construction: it overwrites only what it wrote itself, and
finds out before the work starts that a path cannot be written.

A directory a command fills (`artistream synth OUT`, the demo's and the bench's sequences) gets a
manifest, `.artistream-manifest`, listing the files in it. Overwriting such a directory removes
exactly those files; a directory that holds anything else, or a symbolic link, is refused.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from streamer.errors import InputError

MANIFEST = ".artistream-manifest"
_HEADER = "# files written by artistream; writing here again removes exactly these\n"


def _files(out: Path) -> list[str]:
    """Every file under `out` (links included, never followed), relative, without the manifest."""
    found = []
    for top, dirs, files in os.walk(out):
        rel = Path(top).relative_to(out)
        found += [(rel / name).as_posix() for name in files]
        found += [(rel / name).as_posix() for name in dirs if os.path.islink(os.path.join(top, name))]
    return sorted(f for f in found if f != MANIFEST)


def clear(out: Path) -> None:
    """Make `out` ready for a new output: absent, empty, or written by artistream before (then its
    listed files are removed, and the folders they leave empty)."""
    out = Path(out)
    if out.is_symlink():
        raise InputError(f"{out}: is a symbolic link; give a directory of its own")
    if not out.exists():
        return
    if not out.is_dir():
        raise InputError(f"{out}: exists and is not a directory")
    present = _files(out)
    manifest = out / MANIFEST
    if not manifest.is_file():
        if present:
            raise InputError(f"{out}: exists and was not written by artistream; choose another path")
        return
    listed = {line for line in manifest.read_text(errors="replace").splitlines() if not line.startswith("#")}
    foreign = [f for f in present if f not in listed]
    if foreign:
        raise InputError(f"{out}: holds {foreign[0]}, which artistream did not write; choose another path")
    for f in present:
        (out / f).unlink()
    for d in sorted({(out / f).parent for f in present}, key=lambda p: len(p.parts), reverse=True):
        while d != out and d.is_dir() and not any(d.iterdir()):
            d.rmdir()
            d = d.parent
    manifest.unlink()


@contextmanager
def writing(out: Path) -> Iterator[Path]:
    """`out` cleared for a command to fill; however the command ends, the files now in it (all its
    own: it started empty) are listed in its manifest, so a later run may overwrite them."""
    out = Path(out)
    clear(out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        yield out
    finally:
        files = _files(out)
        if files:
            (out / MANIFEST).write_text(_HEADER + "".join(f + "\n" for f in files))


def check_writable(path: str | Path, flag: str, directory: bool = False) -> None:
    """Fail now, naming `flag` and `path`, when the file (or with `directory`, the folder) `path`
    cannot be written, rather than after a long run."""
    path = Path(path)
    name = f"{flag}{path}" if flag.endswith(":") else f"{flag} {path}"  # as typed: `--rerun save:PATH`
    if path.is_dir() != directory and path.exists():
        kind = "a directory" if path.is_dir() else "not a directory"
        raise InputError(f"{name}: is {kind}")
    if path.exists() and not os.access(path, os.W_OK):
        raise InputError(f"{name}: is not writable")
    parent = path if directory else path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent  # the folders missing are made when the output is written
    if not parent.is_dir():
        raise InputError(f"{name}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{name}: {parent} is not writable")
