"""A content-addressed cache of results derived from a description (largest stable
steps, spectral abscissae, peak inputs): ``<cache>/derived/<sha256>.json``, never inside
a build entry. The key is the hash of the description and of what was asked, so a stale
value cannot be read. The entries, their locks and the per-process memo of what was read
are ``afmgen.cache``'s (``afmgen.cache.cached``): two processes that need the same value
compute it once."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from afmgen import cache


def cache_root() -> Path:
    """The cache of builds and derived results: ``$AFMGEN_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/afmgen``, else ``~/.cache/afmgen`` (``afmgen.cache.root``)."""
    return cache.root()


def entry(parts: list[str]) -> Path:
    """The file that holds the value of ``parts``: ``<cache>/derived/<sha256 of parts>.json``."""
    return cache.json_entry(parts, "derived")


def cached(parts: list[str], compute: Callable[[], Any]) -> Any:
    """The JSON value stored under the hash of ``parts``, computed and stored on a miss (a
    fresh object on every call; the text is kept per process, as the key fixes the value)."""
    return cache.cached(parts, compute, "derived")
