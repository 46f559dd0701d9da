"""A content-addressed cache of results derived from a description (largest stable
steps, spectral abscissae, peak inputs): ``<cache>/derived/<sha256>.json``, written
atomically, never inside a build entry. The key is the hash of the description and of
what was asked, so a stale value cannot be read."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Callable

from afmgen.files import write_atomic


_ROOTS: dict[tuple, Path] = {}


def cache_root() -> Path:
    """The cache of builds and derived results: ``$AFMGEN_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/afmgen``, else ``~/.cache/afmgen``."""
    env = tuple(os.environ.get(k) for k in ("AFMGEN_CACHE_DIR", "XDG_CACHE_HOME", "HOME"))
    root = _ROOTS.get(env)
    if root is None:
        if env[0]:
            root = Path(env[0])
        else:
            root = Path(env[1] or str(Path.home() / ".cache")) / "afmgen"
        _ROOTS[env] = root
    return root


_READ: dict[tuple[str, str], str] = {}  # (cache folder, key) -> the JSON text this process read or wrote


def entry(parts: list[str]) -> Path:
    """The file that holds the value of ``parts``: ``<cache>/derived/<sha256 of parts>.json``."""
    return cache_root() / "derived" / f"{hashlib.sha256(chr(0).join(parts).encode()).hexdigest()}.json"


def cached(parts: list[str], compute: Callable[[], Any]) -> Any:
    """The JSON value stored under the hash of ``parts``, computed and stored on a miss (a
    fresh object on every call; the text is kept per process, as the key fixes the value)."""
    path = entry(parts)
    folder, key = path.parent, path.stem
    text = _READ.get((str(folder), key))
    if text is not None:
        return json.loads(text)
    try:
        text = path.read_text()
        value = json.loads(text)
        _READ[(str(folder), key)] = text
        return value
    except (OSError, ValueError):
        pass
    value = compute()
    text = json.dumps(value, sort_keys=True)
    _READ[(str(folder), key)] = text
    try:
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(path, lambda fh: fh.write(text.encode()))
    except OSError:
        pass  # a read-only cache costs the recomputation in the next process
    return json.loads(text)
