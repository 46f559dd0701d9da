"""Writing files so that a reader never sees half of one: the content goes to a temporary
sibling, which then replaces the target in one rename (shared by every stage)."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable

from afmgen.errors import InputError


def umask() -> int:
    """The process' file-creation mask."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Create or replace ``path`` with what ``write(file)`` writes, atomically, with the
    permissions an ordinary new file gets. OSError from creating the temporary file
    propagates (the caller words it); on any failure the temporary file is removed."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def check_out_file(path: str | Path, suffixes: tuple[str, ...]) -> Path:
    """An output file path that can be written, checked before any work: one of the
    ``suffixes`` (lower case, with the dot), not a folder, in an existing writable
    folder. InputError naming --out otherwise."""
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise InputError(f"--out: must end in {', '.join(suffixes)}, got {path.name!r}")
    if path.is_dir():
        raise InputError(f"--out: {str(path)!r} is a folder, not a file")
    if not path.parent.is_dir():
        raise InputError(f"--out: folder {str(path.parent)!r} does not exist")
    if not os.access(path.parent, os.W_OK):
        raise InputError(f"--out: folder {str(path.parent)!r} is not writable")
    return path


def source_fingerprint(*files: str | Path) -> str:
    """sha256 over the names and bytes of the given source files (in the given order):
    part of a cache key, so that editing the code that computes a cached value, or
    prints cached code, invalidates it."""
    h = hashlib.sha256()
    for f in files:
        f = Path(f)
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()
