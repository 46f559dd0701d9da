"""Writing a generated tree: the manifest of file hashes and the atomic folder swap."""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

from afmgen.files import umask


def code_hash(files: dict[str, str]) -> str:
    """sha256 over every generated file except manifest.json, in name order."""
    h = hashlib.sha256()
    for name in sorted(files):
        if name == "manifest.json":
            continue
        h.update(name.encode() + b"\0" + files[name].encode() + b"\0")
    return h.hexdigest()


def manifest(files: dict[str, str]) -> dict:
    return {
        "code_sha256": code_hash(files),
        "files": {n: hashlib.sha256(t.encode()).hexdigest() for n, t in sorted(files.items()) if n != "manifest.json"},
    }


def write_tree(files: dict[str, str], out_dir: Path) -> None:
    """Write one scenario's files to ``out_dir``: all files go to a temporary sibling
    folder first, which then replaces ``out_dir`` (the old tree is moved aside and removed
    only after the new one is in place), so a failure never leaves a partial tree."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    old = out_dir.with_name(f".{out_dir.name}.old.{tmp.name}")
    try:
        os.chmod(tmp, 0o777 & ~umask())
        for name, text in files.items():
            (tmp / name).write_text(text)
        if out_dir.exists():
            out_dir.rename(old)
        tmp.rename(out_dir)
    finally:
        if tmp.exists():
            if old.exists() and not out_dir.exists():
                old.rename(out_dir)  # put the previous tree back
            shutil.rmtree(tmp, ignore_errors=True)
        if old.exists():
            shutil.rmtree(old, ignore_errors=True)
