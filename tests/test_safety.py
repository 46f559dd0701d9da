"""The generated C under sanitizers, libFuzzer and cppcheck; build faults; determinism.

The C tools come from Debian's packages (`make tools`, run by `make test`); a missing tool
fails its test with that reason rather than skipping it.

Independent compiles and runs of a test are started together. In a run in one process
(`pytest` alone), the fuzz harnesses are built and run one after the other in a
background thread from the start of the session (conftest calls `start_in_background`),
and each test_fuzz_the_loop waits for and checks its scenario's run; in a parallel run
(`make test` uses pytest-xdist, one worker per core) each test fuzzes itself.
"""

import glob
import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from afmgen.run.build import compile_tree, ensure_built
from afmgen.codegen import c_name
from afmgen.design import describe
from afmgen.errors import BuildError
from afmgen.paths import GENERATED_DIR
from afmgen.run.runtime import simulate
from conftest import SCENARIOS

HARNESS = os.path.join(os.path.dirname(__file__), "c", "fuzz_loop.c")
FUZZ_SECONDS = int(os.environ.get("AFMGEN_FUZZ_SECONDS", "3"))  # per scenario; 60 for a deep run


def _tool(name):
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} is not installed (make tools installs it from Debian's packages)")
    return path


def _sources(scenario):
    p = c_name(scenario)
    d = GENERATED_DIR / scenario
    return p, d, [str(d / f"{p}_sim.c"), str(d / f"{p}_kernels.c")]


def _together(cmds, capture=True, check=False, timeout=600):
    """Run the commands at the same time; their CompletedProcess, in order. capture=False
    leaves the output to pytest's capture; check=True raises CalledProcessError for the
    first command that failed, as subprocess.run(check=True) does."""
    out = subprocess.PIPE if capture else None
    procs = [subprocess.Popen(c, stdout=out, stderr=out, text=True) for c in cmds]
    try:
        outs = [p.communicate(timeout=timeout) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    done = [subprocess.CompletedProcess(c, p.returncode, o, e) for c, p, (o, e) in zip(cmds, procs, outs)]
    if check:
        for d in done:
            d.check_returncode()
    return done


def test_cppcheck_on_generated():
    cppcheck = _tool("cppcheck")
    cmds = []
    for scenario in SCENARIOS:
        d = GENERATED_DIR / scenario
        cmds.append([cppcheck, "--error-exitcode=1", "--enable=warning,portability,performance", "--std=c99", "--quiet",
                     f"-I{d}", *sorted(glob.glob(str(d / "*.c")))])
    for scenario, r in zip(SCENARIOS, _together(cmds, timeout=300)):
        assert r.returncode == 0 and r.stderr.strip() == "", (scenario, r.stderr)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_standalone_runs_clean_under_asan_ubsan(scenario, tmp_path):
    """The standalone main (the scenario's default integrator and step, both references,
    |u| <= 1.9 V as for output feedback) runs without a sanitizer report and prints
    exactly what the optimised build prints."""
    gcc = _tool("gcc")
    p, d, src = _sources(scenario)
    main = str(d / f"main_{p}.c")
    san, opt = tmp_path / "san", tmp_path / "opt"
    flags = ["-std=c99", "-ffp-contract=off", f"-I{d}"]
    _together([[gcc, "-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all", *flags,
                "-o", str(san), main, *src, "-lm"],
               [gcc, "-O2", *flags, "-o", str(opt), main, *src, "-lm"]], capture=False, check=True)
    dt = "2e-9" if scenario == "cascaded-ehgo" else "1e-9"
    cases = (["2e-6", dt, "zero", "1.9"], ["2e-6", dt, "raster", "1.9"])
    runs = _together([[str(exe), *args] for args in cases for exe in (san, opt)])
    for a, b in zip(runs[0::2], runs[1::2]):
        assert a.returncode == 0 and a.stderr == "", a.stderr[-2000:]
        assert a.stdout == b.stdout and len(a.stdout.splitlines()) >= 2


def _fuzz(scenario, folder):
    """Build the libFuzzer harness of a scenario in folder and run it for FUZZ_SECONDS:
    (build, run) CompletedProcess, run None if the build failed."""
    clang = _tool("clang")
    p, d, src = _sources(scenario)
    exe = folder / "fuzz"
    build = subprocess.run(
        [clang, "-O1", "-g", "-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=all",
         f"-DSIM_HEADER=\"{p}_sim.h\"", f"-DP={p}", f"-DPU={p.upper()}", f"-I{d}", "-o", str(exe), HARNESS, *src, "-lm"],
        capture_output=True, text=True, timeout=600,
    )
    if build.returncode != 0:
        return build, None
    corpus = folder / "corpus"
    corpus.mkdir()
    run = subprocess.run(
        [str(exe), f"-max_total_time={FUZZ_SECONDS}", "-seed=1", "-print_final_stats=1",
         f"-artifact_prefix={folder}/", str(corpus)],
        capture_output=True, text=True, timeout=FUZZ_SECONDS + 300,
    )
    return build, run


_FUZZ = {}  # scenario -> Future of _fuzz(scenario, folder), started by start_in_background


def start_in_background(items, tmp_path_factory):
    """Called by conftest at the start of the session with this module's selected tests:
    build and run the fuzz harness of every selected test_fuzz_the_loop scenario, one after
    the other, in a background thread. Returns what stops it at the end of the session."""
    scenarios = [i.callspec.params["scenario"] for i in items if i.originalname == "test_fuzz_the_loop"]
    if not scenarios:
        return lambda: None
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="fuzz")
    for sc in scenarios:
        _FUZZ[sc] = pool.submit(_fuzz, sc, tmp_path_factory.mktemp(f"fuzz-{sc}"))
    return lambda: pool.shutdown(cancel_futures=True)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_fuzz_the_loop(scenario, tmp_path):
    """libFuzzer feeds arbitrary doubles (NaN, inf, subnormal, huge) as state, time,
    parameters and step to the RHS, the control law and every integrator, for
    $AFMGEN_FUZZ_SECONDS per scenario (default 3: a smoke run of every harness, some 1e5
    inputs each); `AFMGEN_FUZZ_SECONDS=60 pytest tests/test_safety.py -k fuzz` is a deep run.
    The harness is built and run in the background from the start of the session (module
    docstring); without that, here."""
    job = _FUZZ.pop(scenario, None)
    build, r = job.result() if job is not None else _fuzz(scenario, tmp_path)
    assert build.returncode == 0, build.stderr[-2000:]
    assert r.returncode == 0, r.stderr[-3000:]
    runs = int(re.search(r"stat::number_of_executed_units:\s*(\d+)", r.stderr).group(1))
    assert runs > 1000
    print(f"{scenario}: {runs} fuzz inputs, no finding")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_failing_kernel_is_reported(scenario, tmp_path):
    """Every kernel call's return is checked: a CasADi kernel that fails (here: wrappers
    that fail after a budget of calls, tests/c/kernel_fault.c) stops the loop with
    KERNEL_ERROR, steps and x_final those before the failed step, for every integrator
    and for the control kernel while recording; the eval functions report it too."""
    gcc = _tool("gcc")
    p, d, _ = _sources(scenario)
    flags = ["-std=c99", "-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all", f"-I{d}"]
    renames = [f"-D{p}_{k}=failing_{k}" for k in ("rhs", "rhs_explicit", "control")]
    harness = os.path.join(os.path.dirname(__file__), "c", "kernel_fault.c")
    objs, compiles = [], []
    for src, extra in ((str(d / f"{p}_sim.c"), renames), (str(d / f"{p}_kernels.c"), []),
                       (harness, [f'-DSIM_HEADER="{p}_sim.h"', f'-DKERNELS_HEADER="{p}_kernels.h"', f"-DP={p}",
                                  f"-DPU={p.upper()}"])):
        objs.append(str(tmp_path / (os.path.basename(src) + ".o")))
        compiles.append([gcc, *flags, *extra, "-c", "-o", objs[-1], src])
    _together(compiles, capture=False, check=True)
    exe = tmp_path / "kernel_fault"
    subprocess.run([gcc, *flags, "-o", str(exe), *objs, "-lm"], check=True, timeout=600)
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and r.stderr == "", (r.returncode, r.stderr[-2000:])
    assert "kernel faults reported for 5 integrators" in r.stdout


def test_no_compiler_is_a_build_error(model, tmp_path, monkeypatch):
    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-cc")
    with pytest.raises(BuildError, match="C compiler 'no-such-cc' not found"):
        ensure_built(describe(model, "pd"))


def test_compiler_error_is_reported(tmp_path):
    (tmp_path / "bad_sim.c").write_text("int f(void) { return undeclared; }\n")
    with pytest.raises(BuildError) as info:
        compile_tree(tmp_path, {"bad_sim.c": ""}, tmp_path / "lib.so", tmp_path / "log")
    msg = str(info.value)
    assert "error" in msg and "undeclared" in msg and "\n" not in msg
    assert "undeclared" in (tmp_path / "log").read_text()


def test_cli_build_failure_exit_4(tmp_path):
    env = {**os.environ, "AFMGEN_CACHE_DIR": str(tmp_path), "CC": "no-such-cc"}
    r = subprocess.run([sys.executable, "-m", "afmgen.cli", "simulate", "pd", "--t-end", "1e-6"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 4 and r.stderr.startswith("afmgen: build: C compiler 'no-such-cc' not found")


def test_simulation_is_deterministic(model, tmp_path):
    """Same model, same arguments: bit-identical rows, in-process and across processes."""
    a = simulate(model, "combined-hgo", t_end=2e-5, record_every=10)
    b = simulate(model, "combined-hgo", t_end=2e-5, record_every=10)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    files = [tmp_path / f"r{k}.npz" for k in range(2)]  # two processes, run at the same time
    _together([[sys.executable, "-m", "afmgen.cli", "simulate", "cascaded-ehgo", "--t-end", "2e-5",
                "--out", str(out), "--quiet"] for out in files], capture=False, check=True, timeout=300)
    outs = [np.load(out) for out in files]
    for key in ("t", "x_t", "u", "f_hat", "sigma_1"):
        assert np.array_equal(outs[0][key], outs[1][key]), key
