"""afmgen's caches: the one on disk, shared by every process, and the memos of one process.

On disk (``root()``: ``$AFMGEN_CACHE_DIR``, else ``$XDG_CACHE_HOME/afmgen``, else
``~/.cache/afmgen``) every entry is content-addressed: its name is a hash of what
decides its content (``digest(parts)``), so a stale entry is never read and deleting the
folder (``rm -rf``) only costs the recomputation. What lives there:

* ``<key>/``: a build of a scenario's generated C (``afmgen.run.build``);
* ``fmu/<key>/``: an FMU's compiled binary (``afmgen.fmu``);
* ``derived/<sha256>.json``: values derived from a description, a run-time record
  (``afmgen.run.derived``, ``afmgen.run.record``), ``derived/<sha256>.npy``: the
  exponential method's tables (``afmgen.run.adaptive``).

Every entry is made under one discipline. A reader takes an entry that is there without
waiting. On a miss the entry's lock (``<entry>.lock`` beside it, an exclusive ``fcntl``
lock) is taken and the entry looked up again (another process may have made it while
this one waited); only then is it computed, written to a temporary sibling and renamed
into place, so a half-written entry is never visible, and two processes that need the
same entry compute it once: one makes it, the other waits and reads it. An entry that
fails its check (corrupted, or from an interrupted older afmgen) is replaced the same
way. A cache that cannot be written costs the recomputation and nothing else.

In memory, a process keeps what it computed or read in memos: dicts registered here by
name (``memo(name)``), each used by one module with its own keys. ``clear_memos()``
empties all of them, as in a new process: for a long-running process, and for tests,
that change files (model files, sources, compilers, cache entries) under a running
process. This module sits at the bottom of the stages, beside ``afmgen.files``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator, TypeVar

from afmgen.files import write_atomic

__all__ = ["cached", "clear_memos", "digest", "installed_version", "json_entry", "memo", "memos", "publish_folder",
           "root", "stored"]

T = TypeVar("T")

_MEMOS: dict[str, dict] = {}  # the registry: name -> that memo


def memo(name: str) -> dict:
    """The per-process memo registered under ``name`` (a dict, empty at first; the same
    dict for the same name). ``clear_memos`` empties it with every other."""
    return _MEMOS.setdefault(name, {})


def memos() -> dict[str, dict]:
    """The registered memos by name (a copy of the registry; the dicts themselves)."""
    return dict(_MEMOS)


def clear_memos() -> None:
    """Empty every registered memo: the process forgets what it computed and read, and
    asks the disk cache (and the files behind it) again. For a long-running process, and
    for tests, that change files under a running process."""
    for d in _MEMOS.values():
        d.clear()


_ROOTS = memo("afmgen.cache.roots")  # (AFMGEN_CACHE_DIR, XDG_CACHE_HOME, HOME) -> the root


def root() -> Path:
    """The cache folder: ``$AFMGEN_CACHE_DIR``, else ``$XDG_CACHE_HOME/afmgen``, else
    ``~/.cache/afmgen`` (not created here)."""
    env = tuple(os.environ.get(k) for k in ("AFMGEN_CACHE_DIR", "XDG_CACHE_HOME", "HOME"))
    folder = _ROOTS.get(env)
    if folder is None:
        if env[0]:
            folder = Path(env[0])
        else:
            folder = Path(env[1] or str(Path.home() / ".cache")) / "afmgen"
        _ROOTS[env] = folder
    return folder


def digest(parts: list[str]) -> str:
    """sha256 (hex) of ``parts`` joined by NUL: the name of the entry that holds their value."""
    return hashlib.sha256(chr(0).join(parts).encode()).hexdigest()


@contextlib.contextmanager
def _locked(entry: Path) -> Iterator[None]:
    """Hold the exclusive lock of ``entry`` (the file ``<entry>.lock`` beside it). OSError
    if the lock file cannot be opened (a cache that cannot be written). Unlocked
    explicitly, so that a process forked meanwhile, holding a copy of the descriptor, does
    not keep it."""
    with open(entry.with_name(entry.name + ".lock"), "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _discard(folder: Path) -> None:
    """Remove an invalid folder entry: first renamed aside (one step, so no reader sees it
    half deleted), then deleted."""
    aside = Path(tempfile.mkdtemp(prefix=f".{folder.name}.stale.", dir=folder.parent))
    os.replace(folder, aside / folder.name)
    shutil.rmtree(aside, ignore_errors=True)


def publish_folder(entry: Path, fill: Callable[[Path], None], check: Callable[[Path], T | None]) -> tuple[T | None, bool]:
    """The folder entry ``entry``, made on a miss: (``check(entry)``, whether it was
    there). ``check`` returns None for a missing or invalid entry. On a miss, under the
    entry's lock, ``fill(folder)`` writes the content into an empty temporary sibling,
    which is then renamed to ``entry`` (an invalid entry is discarded first); the result
    is ``check(entry)`` again, None if what ``fill`` wrote does not pass. Errors of
    ``fill`` propagate, and its temporary folder is removed."""
    hit = check(entry)
    if hit is not None:
        return hit, True
    entry.parent.mkdir(parents=True, exist_ok=True)
    with _locked(entry):
        hit = check(entry)  # another process may have made it while this one waited
        if hit is not None:
            return hit, True
        tmp = Path(tempfile.mkdtemp(prefix=f".{entry.name}.", dir=entry.parent))
        try:
            fill(tmp)
            if entry.exists():
                _discard(entry)
            tmp.rename(entry)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        return check(entry), False


def stored(entry: Path, load: Callable[[Path], T], compute: Callable[[], T],
           dump: Callable[[T, BinaryIO], None]) -> T:
    """The value of the file entry ``entry``: ``load(entry)`` when it is there (``load``
    raises OSError or ValueError for a missing or stale file), else ``compute()``, under
    the entry's lock, written by ``dump(value, file)`` to a temporary sibling and renamed
    into place. A cache that cannot be written (no folder, no lock, no room) only costs
    the recomputation."""
    try:
        return load(entry)
    except (OSError, ValueError):
        pass
    with contextlib.ExitStack() as stack:
        try:
            entry.parent.mkdir(parents=True, exist_ok=True)
            stack.enter_context(_locked(entry))
            locked = True
        except OSError:
            locked = False  # a read-only cache: computed here, stored nowhere
        if locked:
            try:
                return load(entry)  # another process may have stored it while this one waited
            except (OSError, ValueError):
                pass
        value = compute()
        if locked:
            with contextlib.suppress(OSError):
                write_atomic(entry, lambda fh: dump(value, fh))
        return value


def json_entry(parts: list[str], kind: str = "derived") -> Path:
    """The file that holds the JSON value of ``parts``: ``<cache>/<kind>/<digest>.json``."""
    return root() / kind / f"{digest(parts)}.json"


_READ = memo("afmgen.cache.read")  # (cache folder, key) -> the JSON text this process read or wrote


def _json_text(path: Path) -> str:
    text = path.read_text()
    json.loads(text)  # ValueError for a damaged file: recomputed
    return text


def cached(parts: list[str], compute: Callable[[], Any], kind: str = "derived") -> Any:
    """The JSON value stored under the digest of ``parts`` (``json_entry``), computed and
    stored on a miss (``stored``: one process computes, another waits and reads it). A
    fresh object on every call; the text is kept per process, as the key fixes the value."""
    path = json_entry(parts, kind)
    key = (str(path.parent), path.stem)
    text = _READ.get(key)
    if text is None:
        text = stored(path, _json_text, lambda: json.dumps(compute(), sort_keys=True),
                      lambda t, fh: fh.write(t.encode()))
        _READ[key] = text
    return json.loads(text)


_VERSIONS = memo("afmgen.cache.versions")  # distribution (normalised name) -> version, read once per process


def _norm(name: str) -> str:
    return name.lower().replace("-", "_").replace(".", "_")


def installed_version(name: str) -> str:
    """The version of the installed distribution ``name`` (e.g. "casadi"), from the name of
    its ``<name>-<version>.dist-info`` folder on sys.path (the first one, as imports find
    it), without importing the package or importlib.metadata (tens of milliseconds in a
    fresh process); "" when not found. Part of cache keys: a value computed with another
    version is not read."""
    if not _VERSIONS:
        import sys  # noqa: PLC0415

        _VERSIONS[""] = ""
        for entry in sys.path:
            try:
                with os.scandir(entry or ".") as it:
                    names = [e.name for e in it if e.name.endswith(".dist-info")]
            except OSError:
                continue
            for n in names:
                dist, _, version = n[: -len(".dist-info")].partition("-")
                _VERSIONS.setdefault(_norm(dist), version)
    return _VERSIONS.get(_norm(name), "")
