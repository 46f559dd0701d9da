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


def cache_root() -> Path:
    """The cache of builds and derived results: ``$AFMGEN_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/afmgen``, else ``~/.cache/afmgen``."""
    if os.environ.get("AFMGEN_CACHE_DIR"):
        return Path(os.environ["AFMGEN_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "afmgen"


def cached(parts: list[str], compute: Callable[[], Any]) -> Any:
    """The JSON value stored under the hash of ``parts``, computed and stored on a miss."""
    key = hashlib.sha256("\0".join(parts).encode()).hexdigest()
    folder = cache_root() / "derived"
    path = folder / f"{key}.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        pass
    value = compute()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(path, lambda fh: fh.write(json.dumps(value, sort_keys=True).encode()))
    except OSError:
        pass  # a read-only cache only costs the recomputation
    return value
