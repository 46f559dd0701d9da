"""afmgen.cache: one lock discipline for every entry on disk (two processes make an entry
once, the other waits and reads it; a half-written entry is never visible; a damaged one
is replaced; an unwritable cache only costs the recomputation), and one registry of the
per-process memos (clear_memos empties all of them, and a module-level memo that is not
registered fails a scan of afmgen's sources)."""

import ast
import importlib
import json
import os
import pkgutil
import subprocess
import sys
import time

import pytest

import afmgen
from afmgen import cache
from conftest import ROOT

PACKAGE = ROOT / "afmgen"

# One process publishing the folder entry "made" and the JSON value of ["value"]: each
# making logs its pid, and takes long enough for the other process to arrive meanwhile.
_MAKER = """
import json, os, sys, time
from pathlib import Path
from afmgen import cache

log = Path(sys.argv[1])

def note(what):
    with open(log, "a") as fh:
        fh.write(f"{what} {os.getpid()}\\n")

def fill(folder):
    note("fill")
    (folder / "a.txt").write_text("first half")
    time.sleep(1.0)
    (folder / "b.txt").write_text("second half")

def check(folder):
    try:
        return (folder / "a.txt").read_text() + "|" + (folder / "b.txt").read_text()
    except OSError:
        return None

def compute():
    note("compute")
    time.sleep(1.0)
    return {"pid": os.getpid()}

got, was_there = cache.publish_folder(cache.root() / "made", fill, check)
value = cache.cached(["value"], compute)
print(json.dumps({"folder": got, "was_there": was_there, "value": value}))
"""


def test_two_processes_make_an_entry_once_and_read_the_same(tmp_path):
    """Both processes start on an empty cache: one fills the folder entry and computes the
    value, the other waits on the entries' locks and reads what the first made. Watched
    meanwhile, the folder entry is never there half written."""
    folder, log = tmp_path / "cache", tmp_path / "log.txt"
    env = {**os.environ, "AFMGEN_CACHE_DIR": str(folder)}
    procs = [subprocess.Popen([sys.executable, "-c", _MAKER, str(log)], env=env, stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    seen = set()
    while any(p.poll() is None for p in procs):
        entry = folder / "made"
        if entry.exists():
            seen.add(tuple(sorted(f.name for f in entry.iterdir())))
        time.sleep(0.01)
    outs = [json.loads(p.communicate(timeout=60)[0]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert seen <= {("a.txt", "b.txt")}  # complete, or not there at all
    lines = log.read_text().split()
    assert lines.count("fill") == 1 and lines.count("compute") == 1  # made once, for both
    assert outs[0]["folder"] == outs[1]["folder"] == "first half|second half"
    assert sorted(o["was_there"] for o in outs) == [False, True]
    assert outs[0]["value"] == outs[1]["value"]
    assert not [p.name for p in folder.iterdir() if p.name.startswith(".")]  # no temporary left behind
    (stored,) = (folder / "derived").glob("*.json")
    assert stored.name == cache.digest(["value"]) + ".json" and (folder / "made.lock").is_file()


def test_a_damaged_folder_entry_is_replaced(tmp_path, monkeypatch):
    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path))
    entry = cache.root() / "e"
    entry.mkdir()
    (entry / "value").write_text("damaged")

    def check(folder):
        text = (folder / "value").read_text() if (folder / "value").is_file() else ""
        return text if text == "good" else None

    got, was_there = cache.publish_folder(entry, lambda f: (f / "value").write_text("good"), check)
    assert (got, was_there) == ("good", False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e", "e.lock"]  # the damaged one is gone, not set aside
    assert cache.publish_folder(entry, lambda f: pytest.fail("made twice"), check) == ("good", True)


def test_a_failed_fill_leaves_no_entry(tmp_path, monkeypatch):
    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path))

    def fill(folder):
        (folder / "half").write_text("x")
        raise RuntimeError("compiler failed")

    with pytest.raises(RuntimeError):
        cache.publish_folder(cache.root() / "e", fill, lambda f: None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.lock"]


def test_an_unwritable_cache_costs_the_recomputation(tmp_path, monkeypatch, fresh_memos):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(blocker / "cache"))  # below a file: nothing can be made
    calls = []
    assert cache.cached(["x"], lambda: calls.append(1) or [1.5]) == [1.5]
    assert cache.cached(["x"], lambda: calls.append(1) or [1.5]) == [1.5] and len(calls) == 1  # kept in memory
    fresh_memos()
    assert cache.cached(["x"], lambda: calls.append(1) or [1.5]) == [1.5] and len(calls) == 2


def test_a_derived_value_is_a_fresh_object_and_a_damaged_file_is_recomputed(tmp_path, monkeypatch, fresh_memos):
    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path))
    a = cache.cached(["y"], lambda: {"v": [1, 2]})
    a["v"].append(3)
    assert cache.cached(["y"], lambda: pytest.fail("computed again")) == {"v": [1, 2]}
    cache.json_entry(["y"]).write_text("{damaged")
    fresh_memos()
    assert cache.cached(["y"], lambda: {"v": [4]}) == {"v": [4]}
    assert json.loads(cache.json_entry(["y"]).read_text()) == {"v": [4]}


def test_the_root_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path / "a"))
    assert cache.root() == tmp_path / "a"
    monkeypatch.delenv("AFMGEN_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.root() == tmp_path / "xdg" / "afmgen"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.root() == tmp_path / "home" / ".cache" / "afmgen"


def _import_every_module():
    for info in pkgutil.walk_packages(afmgen.__path__, "afmgen."):
        if not info.name.endswith(".__main__"):  # `python -m afmgen.cli` runs the command line on import
            importlib.import_module(info.name)


def test_clear_memos_empties_every_registered_memo(model, fresh_memos):
    from afmgen.run.runtime import simulate

    _import_every_module()
    simulate(model, "nonlinear", t_end=1e-6)  # fills the run's memos with real entries
    held = cache.memos()
    assert len(held) >= 20 and sum(map(bool, held.values())) >= 8
    for d in held.values():
        d.setdefault(("a key no module uses",), None)
    cache.clear_memos()
    assert all(not d for d in cache.memos().values())
    assert cache.memos().keys() == held.keys()
    assert all(cache.memos()[n] is d for n, d in held.items())  # emptied, not replaced: the modules hold them


# Module-level names that are mutated and are not registered memos, each with its reason.
ALLOWED_STATE = {
    ("cache.py", "_MEMOS"): "the registry of the memos itself",
    ("sweep/worker.py", "_IN_TASK"): "a pool worker's signal state (is a batch running?), read by its SIGTERM "
                                      "handler: not a derived value, and clearing it would be wrong",
}
ALLOWED_CACHE_DECORATORS: dict[tuple[str, str], str] = {}  # none: every per-process memo is registered
_MUTATORS = {"add", "append", "clear", "discard", "extend", "insert", "pop", "popitem", "remove", "setdefault", "update"}


def _is_memo_call(value) -> bool:
    return isinstance(value, ast.Call) and getattr(value.func, "id", getattr(value.func, "attr", None)) == "memo"


def _module_state(tree: ast.Module) -> tuple[dict[str, ast.AST], set[str], dict[str, str]]:
    """(module-level name -> its value, names mutated or rebound in the module's functions,
    memo name -> the module-level name registered under it)."""
    values, registered = {}, {}
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        for t in targets:
            if isinstance(t, ast.Name) and node.value is not None:
                values[t.id] = node.value
                if _is_memo_call(node.value):
                    registered[node.value.args[0].value] = t.id
    mutated = set()
    functions = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))]
    for node in (n for f in functions for n in ast.walk(f)):  # at import, a table is only being built
        if isinstance(node, ast.Global):
            mutated.update(node.names)
        elif isinstance(node, (ast.Subscript, ast.Attribute)) and isinstance(node.ctx, (ast.Store, ast.Del)):
            if isinstance(node.value, ast.Name):
                mutated.add(node.value.id)
        elif isinstance(node, ast.AugAssign) and isinstance(node.target, ast.Name):
            mutated.add(node.target.id)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in _MUTATORS:
            if isinstance(node.func.value, ast.Name):
                mutated.add(node.func.value.id)
    return values, mutated, registered


def _cache_decorators(tree: ast.Module) -> list[str]:
    names = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for dec in node.decorator_list:
                d = dec.func if isinstance(dec, ast.Call) else dec
                if getattr(d, "attr", getattr(d, "id", None)) in ("cache", "lru_cache"):
                    names.append(node.name)
    return names


def test_every_module_level_memo_is_registered():
    """An AST scan of afmgen/: a module-level name that the module's functions mutate (item
    or attribute assignment, a mutating method, `global`) must be a registered memo
    (``name = memo("...")``), and no function is memoised by functools.cache or lru_cache,
    unless listed above with its reason. Every memo's name is used by one module only."""
    unregistered, decorated, names = [], [], {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        tree = ast.parse(path.read_text(), str(path))
        values, mutated, registered = _module_state(tree)
        for name in sorted(mutated & values.keys()):
            if not _is_memo_call(values[name]) and (rel, name) not in ALLOWED_STATE:
                unregistered.append(f"{rel}: {name}")
        decorated += [f"{rel}: {f}" for f in _cache_decorators(tree) if (rel, f) not in ALLOWED_CACHE_DECORATORS]
        for memo_name in registered:
            names.setdefault(memo_name, []).append(rel)
    assert not unregistered, f"module-level state that is not a registered memo (afmgen.cache.memo): {unregistered}"
    assert not decorated, f"functions memoised outside the registry (use afmgen.cache.memo): {decorated}"
    assert {n: m for n, m in names.items() if len(m) > 1} == {}
    _import_every_module()
    assert names.keys() <= cache.memos().keys()
    assert len(names) >= 20


def test_the_scan_sees_an_unregistered_memo():
    values, mutated, _ = _module_state(ast.parse("_SEEN = {}\ndef f(k):\n    _SEEN[k] = 1\n"))
    assert "_SEEN" in mutated and not _is_memo_call(values["_SEEN"])
    values, mutated, registered = _module_state(ast.parse("_SEEN = memo('x')\ndef f(k):\n    _SEEN[k] = 1\n"))
    assert _is_memo_call(values["_SEEN"]) and registered == {"x": "_SEEN"}
    _, mutated, _ = _module_state(ast.parse("_ONE = None\ndef f():\n    global _ONE\n    _ONE = 2\n"))
    assert "_ONE" in mutated
    assert _cache_decorators(ast.parse("import functools\n@functools.cache\ndef f():\n    return 1\n")) == ["f"]


def test_only_the_cache_module_locks():
    """One lock discipline: no other module of afmgen takes file locks of its own."""
    users = [p.relative_to(PACKAGE).as_posix() for p in sorted(PACKAGE.rglob("*.py")) if "fcntl" in p.read_text()]
    assert users == ["cache.py"]


def test_installed_version_is_read_once_per_process(fresh_memos):
    import numpy

    fresh_memos()
    assert not cache.memos()["afmgen.cache.versions"]
    assert cache.installed_version("numpy") == numpy.__version__ and cache.memos()["afmgen.cache.versions"]
