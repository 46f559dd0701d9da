import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _scenario_table():
    """The scenarios of the thesis model file, in its order: all of them, those with state
    feedback (no observer) and those with output feedback (an observer). Every test file
    takes its scenario lists from here (`from conftest import SCENARIOS`)."""
    from afmgen.modelfile.schema import load_model

    scenarios = load_model().scenarios
    return (list(scenarios), [n for n, s in scenarios.items() if s.observer is None],
            [n for n, s in scenarios.items() if s.observer is not None])


SCENARIOS, STATE_FEEDBACK, OUTPUT_FEEDBACK = _scenario_table()


def run_cli(args, capsys):
    """`afmgen ARGS` in this process: (exit code, stdout, stderr). `main` returns the code;
    argparse errors leave through SystemExit(2), which is caught here and its code returned."""
    from afmgen.cli import main

    capsys.readouterr()  # what earlier code printed is not this command's output
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="session")
def model():
    from afmgen.modelfile.schema import load_model

    return load_model()


@pytest.fixture(scope="session", autouse=True)
def _cache_dir(tmp_path_factory):
    """Build into a per-session cache so tests never depend on a developer's cache. The
    workers of a parallel run (pytest-xdist, `make test`) share one: the build cache
    locks each entry, so a scenario is compiled once for all of them."""
    if "AFMGEN_TEST_SHARED_CACHE" not in os.environ:
        base = tmp_path_factory.getbasetemp()
        folder = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "afmgen-cache"
        folder.mkdir(exist_ok=True)
        os.environ["AFMGEN_CACHE_DIR"] = str(folder)
    yield


@pytest.fixture
def fresh_memos():
    """``afmgen.cache.clear_memos``, to call in a test as often as it needs a process that
    remembers nothing; what the memos held before the test is given back after it (and
    what the test put in them dropped), so later tests see the process as it was."""
    from afmgen import cache

    saved = {name: dict(d) for name, d in cache.memos().items()}
    yield cache.clear_memos
    for name, d in cache.memos().items():
        d.clear()
        d.update(saved.get(name, {}))


@pytest.fixture(scope="session", autouse=True)
def _background(request, tmp_path_factory):
    """When the suite runs in one process (`pytest` alone, on one core), a test module may hand long independent
    work to the other core from the start of the session by defining
    `start_in_background(items, tmp_path_factory)` (items: its selected tests), which
    returns what stops that work. test_safety.py builds and runs its fuzz harnesses so."""
    if request.config.option.collectonly or os.environ.get("PYTEST_XDIST_WORKER"):
        yield  # a parallel run has its own workers for that: each test then does its own work
        return
    stops = []
    modules = {}
    for item in request.session.items:
        modules.setdefault(getattr(item, "module", None), []).append(item)
    for module, items in modules.items():
        start = getattr(module, "start_in_background", None)
        if start is not None:
            stops.append(start(items, tmp_path_factory))
    yield
    for stop in stops:
        stop()
