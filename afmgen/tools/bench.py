"""`afmgen bench` / `make bench`: the generated loop against what a user would reach for.

For each scenario, on the same model, zero reference and step, one run measures:
  * the generated C loop, every integrator stable at the scenario's step;
  * a hand-written C RK4 of the same equations (bench/handwritten.c; state feedback);
  * CasADi's own routes: the RK4 step as a CasADi Function called per step from Python,
    and the same step ``mapaccum``-ed over all steps in one call;
  * numpy per-step RK4 (afmgen.run.numpy_loop);
  * scipy's solve_ivp (Radau, BDF, LSODA) on the generated right-hand side via ctypes;
  * jitcode (symengine -> C -> scipy's adaptive integrators; state feedback), if installed.
Each row: ns per step (adaptive methods: per step of the scenario's dt of simulated
time), wall time, peak Python-heap memory (tracemalloc; the C loops allocate nothing),
the final tip-position difference to row 1, and to a high-accuracy reference (the
generated dopri5 at a step 8x smaller, or inside its stability bound). Timings are
medians of repeated runs; they never appear in tests.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from afmgen import abi
from afmgen.run.build import CFLAGS, compile_tree, compiler, ensure_built
from afmgen.modelfile import ModelFile, load_model
from afmgen.modelfile.facts import FIXED_STEP
from afmgen.codegen import render as render_files
from afmgen.design.description import describe
from afmgen.paths import REPO_ROOT
from afmgen.run.runtime import reference_parameters, saturation_bound, simulator, stable_step
from afmgen.run.build import ENSEMBLE_MARCH_ENV
from afmgen.tools.bench_ensemble import bench_ensemble
from afmgen.tools.work_precision import render_work_precision, work_precision

BENCH_DIR = REPO_ROOT / "bench"


class _Budget(Exception):
    """An adaptive solver used up its right-hand-side budget."""


def _median_time(fn, repeats):
    walls, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t)
    return statistics.median(walls), out


def _peak_mem(fn):
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


class _Case:
    """One scenario prepared for benchmarking."""

    def __init__(self, model: ModelFile, scenario: str):
        self.model, self.scenario = model, scenario
        self.sim, self.built = simulator(model, scenario)
        self.desc = describe(model, scenario)
        opts = self.desc.scenario.options
        # the per-step rows compare the fixed-step methods (the adaptive ones: afmgen.tools.work_precision)
        self.dt, self.integrator = opts.dt, self.desc.scenario.fixed_integrator
        obs = self.desc.scenario.observer
        u_max = saturation_bound(model, "zero") if obs else (np.inf,) * 3
        self.p = reference_parameters(model, "zero", u_max)
        self.x0 = self.desc.x0
        self.observer = obs

    def sim_nw(self):
        return len(self.sim.x0)

    def run_c(self, integrator, dt, n):
        return self.sim.run(self.x0, 0, dt, n, n, integrator, self.p)["x_final"]


def _reference(case: _Case, T: float) -> np.ndarray:
    """High-accuracy solution at T: generated dopri5 at dt/8 (inside its stability bound)."""
    h_max, _ = stable_step(case.desc, "dopri5")
    h = min(case.dt / 8, 0.5 * h_max)
    n = int(np.ceil(T / h))
    return case.run_c("dopri5", T / n, n)


def _tip_diff(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a)[0:3] - np.asarray(b)[0:3])))


# The hand-written peer's entry point (bench/handwritten.c), bound like the generated ones.
HANDWRITTEN = abi.Function("simulate", "int", (
    abi.Member("const double*", "par", "the plant's parameters per axis, then the force's"),
    abi.Member("const double*", "K", "the law's gains"),
    abi.Member("double*", "x", "in: the start state, out: the final one"),
    abi.Member("double", "dt", "the step (s)"),
    abi.Member("long long", "n", "steps to take"),
))


def _handwritten_lib(tmp: Path):
    src = BENCH_DIR / "handwritten.c"
    files = {"handwritten.c": src.read_text()}
    (tmp / "handwritten.c").write_text(files["handwritten.c"])
    compile_tree(tmp, files, tmp / "libhw.so", tmp / "hw.log")
    lib = ctypes.CDLL(str(tmp / "libhw.so"))
    abi.bind(lib, "hw_", HANDWRITTEN)
    return lib


def _hw_params(case: _Case):
    axes, tip = case.desc.axes, case.desc.tip
    par = []
    for ax in axes:
        par += [ax.m_t, ax.m_p, ax.k_t, ax.k_p, ax.c_t, ax.c_p, ax.T, ax.eps]
    par += [tip.R_H * tip.r_t / 180, tip.A_H * tip.r_t / 6, tip.z_b]
    K = case.desc.law_gains
    return np.array(par), np.ascontiguousarray(K)


def _casadi_step(case: _Case):
    import casadi as cs  # noqa: PLC0415

    st = case.desc.loop
    fns = st.functions
    w = cs.SX.sym("w", st.n_w)
    t = cs.SX.sym("t")
    h = case.dt
    pr = cs.DM(case.p)
    f = fns["rhs"]
    k1 = f(t, w, pr)
    k2 = f(t + h / 2, w + h / 2 * k1, pr)
    k3 = f(t + h / 2, w + h / 2 * k2, pr)
    k4 = f(t + h, w + h * k3, pr)
    return cs.Function("rk4_step", [w, t], [w + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


def _timed_row(case: _Case, name, n, wall, x_final, ref, mem, note=""):
    """One row of a method that ran: its time per step and its tip's distance to the reference."""
    return {
        "method": name, "steps": n, "wall_s": wall, "ns_per_step": wall / n * 1e9,
        "peak_python_heap_bytes": mem, "tip_diff_to_row1_m": None, "tip_diff_to_reference_m": _tip_diff(x_final, ref),
        "x_final": np.asarray(x_final).tolist(), "note": note, "horizon_s": n * case.dt,
    }


def _generated_rows(case: _Case, n, ref, repeats) -> list[dict]:
    """The generated loop with every fixed-step integrator stable at dt (first: the scenario's default)."""
    rows = []
    integrators = [case.integrator] + [m for m in FIXED_STEP if m != case.integrator]
    for m in integrators:
        h, _ = stable_step(case.desc, m)
        if case.dt > h:
            rows.append({"method": f"generated C, {m}", "note": f"unstable at dt = {case.dt:g} s (bound {h:.3g} s)"})
            continue
        wall, x = _median_time(lambda m=m: case.run_c(m, case.dt, n), repeats)
        rows.append(_timed_row(case, f"generated C, {m}", n, wall, x, ref, _peak_mem(lambda m=m: case.run_c(m, case.dt, 1000))))
    return rows


def _handwritten_row(case: _Case, tmp: Path, n, ref, repeats) -> dict:
    """The hand-written C RK4 (bench/handwritten.c), written for the state-feedback loops only."""
    if case.observer is not None:
        return {"method": "hand-written C, rk4", "note": "not written for the observer loops"}
    lib = _handwritten_lib(tmp)
    par, K = _hw_params(case)
    D = ctypes.POINTER(ctypes.c_double)

    def hw():
        x = case.x0.copy()
        lib.hw_simulate(par.ctypes.data_as(D), K.ctypes.data_as(D), x.ctypes.data_as(D), case.dt, n)
        return x

    wall, x = _median_time(hw, repeats)
    return _timed_row(case, "hand-written C, rk4", n, wall, x, ref, 0)


def _rk4_note(case: _Case) -> str:
    """The note of the RK4 rows at a dt beyond RK4's stability bound ("" within it)."""
    h_rk4, _ = stable_step(case.desc, "rk4")
    return "" if case.dt <= h_rk4 else f"RK4 is beyond its stability bound ({h_rk4:.3g} s) here: diverging"


def _casadi_rows(case: _Case, n, ref, repeats, note) -> list[dict]:
    """CasADi's RK4 step: once per call from a Python loop, and mapaccum over all ``n`` steps in one call."""
    step = _casadi_step(case)

    def per_call():
        x = case.x0
        for k in range(n):
            x = step(x, k * case.dt)
        return np.array(x).ravel()

    wall, x = _median_time(per_call, repeats)
    rows = [_timed_row(case, "CasADi Function per step (Python loop)", n, wall, x, ref, _peak_mem(per_call), note)]
    import casadi as cs  # noqa: PLC0415

    acc = step.mapaccum("acc", n)
    times = cs.DM(np.arange(n) * case.dt).T

    def mapacc():
        return np.array(acc(case.x0, times))[:, -1]

    wall, x = _median_time(mapacc, repeats)
    rows.append(_timed_row(case, "CasADi mapaccum (one call)", n, wall, x, ref, _peak_mem(mapacc), note))
    return rows


def _numpy_row(case: _Case, n_short, repeats, note) -> dict:
    """The numpy closed loop stepped by a Python RK4 loop over a quarter of ``n_short`` steps (at least 100)."""
    from afmgen.run.numpy_loop import closed_loop, rk4  # noqa: PLC0415

    f_np = closed_loop(case.model, case.scenario, case.p)
    n_np = max(100, n_short // 4)
    wall, x = _median_time(lambda: rk4(f_np, case.x0, 0.0, case.dt, n_np), repeats)
    return _timed_row(case, "numpy RK4 (Python loop)", n_np, wall, x, _reference(case, n_np * case.dt),
                      _peak_mem(lambda: rk4(f_np, case.x0, 0.0, case.dt, 50)), note)


def _scipy_rows(case: _Case, n, ref, budget) -> list[dict]:
    """scipy's stiff solve_ivp methods on the generated RHS (through ctypes), each given up after ``budget`` RHS calls."""
    from scipy.integrate import solve_ivp  # noqa: PLC0415

    T = n * case.dt
    scale = np.maximum(np.abs(case.x0), 1e-12)
    scale[3:6] = scale[9:12] = 1e-3
    scale[12:] = np.maximum(scale[12:], 1e-3)
    rows = []
    for method in ("Radau", "BDF", "LSODA"):
        calls = [0, 0.0]

        def f(t, w):
            calls[0] += 1
            calls[1] = t
            if calls[0] > budget:
                raise _Budget
            return case.sim.rhs(t, w, case.p)

        def ivp(method=method):
            calls[0] = 0
            return solve_ivp(f, (0.0, T), case.x0, method=method, rtol=1e-8, atol=1e-8 * scale)

        try:
            t0 = time.perf_counter()
            sol = ivp()
            wall = time.perf_counter() - t0
        except _Budget:
            rows.append({"method": f"scipy solve_ivp {method} (rtol 1e-8)",
                         "note": f"gave up after {budget} RHS calls at t = {calls[1]:.3g} s of {T:.3g} s"})
            continue
        rows.append(_timed_row(case, f"scipy solve_ivp {method} (rtol 1e-8)", n, wall, sol.y[:, -1], ref, None,
                               note=f"adaptive: {sol.t.size - 1} steps, {sol.nfev} RHS calls; ns per dt of simulated time; one run"))
    return rows


def _compare_to_row1(rows: list[dict]) -> None:
    """Set each timed row's ratio and tip difference to the first timed row, then drop the final states."""
    first = next(r for r in rows if "wall_s" in r)
    for r in rows:
        if "wall_s" in r:
            r["ratio_to_row1"] = r["ns_per_step"] / first["ns_per_step"]
            same_horizon = abs(r["horizon_s"] - first["horizon_s"]) < 1e-15
            r["tip_diff_to_row1_m"] = _tip_diff(r["x_final"], first["x_final"]) if same_horizon else None
    for r in rows:
        r.pop("x_final", None)


def bench_scenario(model: ModelFile, scenario: str, quick: bool, tmp: Path) -> dict:
    """Rows of every method on ``scenario``, each compared to row 1 (the generated loop's default integrator)."""
    case = _Case(model, scenario)
    repeats = 1 if quick else 3
    n_long = 20_000 if quick else 200_000
    n_short = 500 if quick else 2000
    T_long, T_short = n_long * case.dt, n_short * case.dt
    ref_long, ref_short = _reference(case, T_long), _reference(case, T_short)
    rows = _generated_rows(case, n_long, ref_long, repeats)
    rows.append(_handwritten_row(case, tmp, n_long, ref_long, repeats))
    rk4_note = _rk4_note(case)
    rows += _casadi_rows(case, n_short, ref_short, repeats, rk4_note)
    rows.append(_numpy_row(case, n_short, repeats, rk4_note))
    rows += _scipy_rows(case, n_short, ref_short, 20_000 if quick else 200_000)
    if case.observer is None:
        rows.append(_jitcode_row(case, T_short, n_short, ref_short, repeats))
    else:
        rows.append({"method": "jitcode", "note": "state-feedback scenarios only"})
    _compare_to_row1(rows)
    return {"scenario": scenario, "dt": case.dt, "default_integrator": case.integrator, "rows": rows,
            "build": _build_times(model, scenario, tmp)}


def _jitcode_row(case, T, n, ref, repeats):
    try:
        import jitcode  # noqa: PLC0415
    except ImportError:
        return {"method": "jitcode", "note": "not installed (pip install '.[bench]')"}
    from afmgen.physics.model import f_ts, plant_vector  # noqa: PLC0415

    K = case.desc.law_gains
    axes, tip = case.desc.axes, case.desc.tip
    y = [jitcode.y(i) for i in range(12)]
    e = y[0:6]
    z = [axes[i].k_t * (y[6 + i] - y[i]) for i in range(3)] + [axes[i].eps * axes[i].k_t * (y[9 + i] - y[3 + i]) for i in range(3)]
    F = [0, 0, f_ts(y[2], tip)]
    u = [sum(K[i, j] * v for j, v in enumerate(e + z + F)) for i in range(3)]
    f_sym = plant_vector(axes, y, u, F)
    t0 = time.perf_counter()
    ode = jitcode.jitcode(f_sym, verbose=False)
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):  # its setup() reads the cwd
        ode.compile_C(extra_compile_args=["-O2", "-ffp-contract=off"], verbose=False)
    ode.set_integrator("dopri5", rtol=1e-8, atol=1e-20)
    compile_s = time.perf_counter() - t0

    def run():
        ode.set_initial_value(case.x0, 0.0)
        return ode.integrate(T)

    wall, x = _median_time(run, repeats)
    return {"method": "jitcode, dopri5 (rtol 1e-8)", "steps": n, "wall_s": wall, "ns_per_step": wall / n * 1e9,
            "peak_python_heap_bytes": None, "tip_diff_to_reference_m": _tip_diff(x, ref), "x_final": list(x),
            "horizon_s": T, "note": f"adaptive; code generation + compilation {compile_s:.1f} s; ns per dt of simulated time"}


def _build_times(model: ModelFile, scenario: str, tmp: Path) -> dict:
    t = time.perf_counter()
    files = render_files(describe(model, scenario))
    gen_s = time.perf_counter() - t
    d = tmp / f"cold-{scenario}"
    d.mkdir()
    for name, text in files.items():
        (d / name).write_text(text)
    t = time.perf_counter()
    compile_tree(d, files, d / "lib.so", d / "log")
    cc_s = time.perf_counter() - t
    t = time.perf_counter()
    ensure_built(describe(model, scenario))
    cached_s = time.perf_counter() - t
    return {"generate_s": gen_s, "compile_s": cc_s, "cached_rebuild_s": cached_s}


def generate_command(tmp: Path, repeats: int) -> dict:
    """Wall time of `afmgen generate` for every scenario of the thesis model in a fresh
    process (imports, designs, loops, firmware maps, C printing, writing), median of
    ``repeats``: what a user waits for after editing a model file."""
    walls = []
    for k in range(repeats):
        out = tmp / f"generate-{k}"
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "afmgen.cli", "generate", "--out", str(out)], capture_output=True, text=True,
                           timeout=600)
        walls.append(time.perf_counter() - t)
        if r.returncode != 0:
            return {"wall_s": None, "note": f"afmgen generate failed: {r.stderr.strip()[:200]}"}
    return {"wall_s": float(np.median(walls)), "repeats": repeats, "note": ""}


# The first-run table: commands a user types, each in a fresh process on a warm cache
# (its build, run-time record and derived results stored by a first call), against its
# peer; (label, peer label, our command, the peer's command, the speed-up aimed at).
FIRST_RUN = (
    ("nonlinear, raster, 5 ms, auto at rtol 1e-8", "the same with --integrator rk4 --dt 1e-9",
     ["simulate", "nonlinear", "--reference", "raster", "--t-end", "5e-3", "--rtol", "1e-8", "--quiet"],
     ["afmgen.cli", "simulate", "nonlinear", "--reference", "raster", "--t-end", "5e-3", "--integrator", "rk4",
      "--dt", "1e-9", "--quiet"], 5.0),
    ("combined-hgo, zero, 2 ms, etd3 at rtol 1e-6", "a scipy solve_ivp Radau script (rtol 1e-6, CasADi RHS and Jacobian)",
     ["simulate", "combined-hgo", "--reference", "zero", "--t-end", "2e-3", "--rtol", "1e-6", "--quiet"],
     ["afmgen.tools.radau_peer", "--scenario", "combined-hgo", "--reference", "zero", "--t-end", "2e-3",
      "--rtol", "1e-6"], 10.0),
)


def import_seconds(stderr: str) -> float:
    """The total of ``python -X importtime``'s report: the cumulative times [s] of the
    top-level imports (the lines whose module name is not indented)."""
    total = 0
    for line in stderr.splitlines():
        if line.startswith("import time:") and line.count("|") == 2:
            _, cumulative, name = line[len("import time:"):].split("|")
            if cumulative.strip().isdigit() and not name.startswith("  "):
                total += int(cumulative)
    return total * 1e-6


def _fresh(module_args: list[str], importtime: bool = False) -> tuple[float, str]:
    """(wall time [s] of ``python -m MODULE ARGS`` in a fresh process, its stderr)."""
    cmd = [sys.executable, *(["-X", "importtime"] if importtime else []), "-m", *module_args]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}  # Python's default: bytecode cached
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=REPO_ROOT, env=env)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(module_args[:3])}: exit {r.returncode}: {r.stderr.strip()[-300:]}")
    return wall, r.stderr


def first_run(repeats: int) -> dict:
    """Wall time and import time (``-X importtime`` total) of a fresh process on a warm
    cache, medians of ``repeats`` runs each (one warming call first), for each command of
    FIRST_RUN and its peer; and of ``python -c pass``, the interpreter alone."""
    def measure(args):
        _fresh(args)  # fills the caches (build, record, derived results)
        walls = [_fresh(args)[0] for _ in range(repeats)]
        imports = [import_seconds(_fresh(args, importtime=True)[1]) for _ in range(repeats)]
        return {"wall_s": statistics.median(walls), "import_s": statistics.median(imports)}

    rows = []
    for label, peer_label, ours, peer, goal in FIRST_RUN:
        a, b = measure(["afmgen.cli", *ours]), measure(peer)
        rows.append({"label": label, "peer": peer_label, "command": "afmgen " + " ".join(ours),
                     "peer_command": "python -m " + " ".join(peer), "ours": a, "theirs": b,
                     "speedup": b["wall_s"] / a["wall_s"], "goal": goal})
    bare = []
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True, env=env)
        bare.append(time.perf_counter() - t)
    return {"rows": rows, "repeats": repeats, "python_s": statistics.median(bare)}


def render_first_run(fr: dict) -> list[str]:
    out = [f"## First run: a fresh process on a warm cache (medians of {fr['repeats']})", "",
           "Each command once to fill the caches, then timed in new processes: wall time of the whole process, and "
           "its import time (the total of `python -X importtime`, measured in separate runs), with Python's "
           "bytecode cache on (as by default; PYTHONDONTWRITEBYTECODE is dropped for these processes). "
           f"`python -c pass` alone takes {fr['python_s']:.3f} s.", "",
           "| run | wall [s] | imports [s] | peer | peer wall [s] | peer imports [s] | speed-up (goal) |",
           "|---|---|---|---|---|---|---|"]
    for r in fr["rows"]:
        a, b = r["ours"], r["theirs"]
        out.append(f"| `{r['command']}` | {a['wall_s']:.3f} | {a['import_s']:.3f} | {r['peer']} | {b['wall_s']:.3f} | "
                   f"{b['import_s']:.3f} | {r['speedup']:.1f}x ({r['goal']:g}x) |")
    return out + [""]


def machine() -> dict:
    cpu = ""
    try:
        cpu = next(l.split(":", 1)[1].strip() for l in Path("/proc/cpuinfo").read_text().splitlines() if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    import casadi  # noqa: PLC0415
    import scipy  # noqa: PLC0415

    cc = subprocess.run([compiler(), "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    import os  # noqa: PLC0415

    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "numpy": np.__version__, "scipy": scipy.__version__, "casadi": casadi.__version__, "cc": cc, "cflags": " ".join(CFLAGS)}


SWEEP_BENCH = """# the acceptance sweep: 20 x 20 = 400 runs of nonlinear control, A_H scale x initial height
scenarios = ["nonlinear"]
[run]
t_end = {t_end:g}
[parameters.A_H]
key = "plant.A_H"
relative = true
range = {{ start = 0.25, stop = 4.0, num = {n}, spacing = "log" }}
[parameters.height]
key = "initial.x_t.z"
range = {{ start = -1.0e-9, stop = 3e-9, num = {n} }}
"""


def bench_sweep(model: ModelFile, quick: bool, tmp: Path) -> dict:
    """Wall time of the acceptance sweep (400 runs of 1 ms; --quick: 100 of 0.2 ms): once
    with a cold build cache (one design and compilation per A_H value), then warm on the
    local default (a process pool over every core), on a Dask LocalCluster of 2 workers
    (cluster start included) and of 1 worker. The Dask overhead is the LocalCluster's wall
    time over the local default's, both with every core."""
    from afmgen.sweep import load, parse_sweep, run_sweep  # noqa: PLC0415  (the sweep rows only)

    n, t_end = (10, 2e-4) if quick else (20, 1e-3)
    sweep = parse_sweep(SWEEP_BENCH.format(n=n, t_end=t_end), "bench-sweep.toml", model=model)
    cache = tmp / "cache"
    old = os.environ.get("AFMGEN_CACHE_DIR")
    os.environ["AFMGEN_CACHE_DIR"] = str(cache)  # cold: a fresh build cache (the workers inherit it)
    try:
        walls = {}
        for label, scheduler in (("cold", None), ("local", None), ("local:2", "local:2"), ("local:1", "local:1")):
            t0 = time.perf_counter()
            run_sweep(sweep, tmp / label.replace(":", "-"), scheduler=scheduler)
            walls[label] = time.perf_counter() - t0
        same = all(load(tmp / "local").identical(load(tmp / k.replace(":", "-"))) for k in ("local:2", "local:1"))
    finally:
        if old is None:
            os.environ.pop("AFMGEN_CACHE_DIR", None)
        else:
            os.environ["AFMGEN_CACHE_DIR"] = old
    return {"runs": sweep.size, "t_end_s": t_end, "variants": n, "cores": os.cpu_count(), "wall_s": walls,
            "dask_overhead": walls["local:2"] / walls["local"] - 1, "scaling_1_to_2": walls["local:1"] / walls["local:2"],
            "identical": same}


# Imaging frames: (scenario, --dt or None for the scenario's own step). A 128 x 128 frame at
# 1 kHz lines is 0.128 s of scanning after the 5 ms settling; --quick scans 128 x 16.
SCAN_CASES = [("nonlinear", None), ("nonlinear", 1e-8), ("combined-hgo", None), ("combined-hgo", 1e-8)]


def bench_scan(model: ModelFile, quick: bool) -> list[dict]:
    """Wall time of one frame of the step sample per SCAN_CASES row, the build and the
    stability analysis done first (not timed), the frame's RMS height error, and (for a
    row with a --dt) the largest difference of its z-piezo image to the same frame at
    the scenario's own step [m]."""
    from afmgen.imaging import build, scan  # noqa: PLC0415  (the scan rows only)

    lines = 16 if quick else 128
    sample = build("step", {"size": (6.4e-8, 6.4e-8), "points": (321, 321)})
    rows, own = [], {}
    for scenario, dt in SCAN_CASES:
        scan(model, scenario, sample, (6e-8, 6e-8), (8, 2), 1000.0, "gap", dt=dt)  # build, stability: cached
        t0 = time.perf_counter()
        f = scan(model, scenario, sample, (6e-8, 6e-8), (128, lines), 1000.0, "gap", dt=dt)
        wall = time.perf_counter() - t0
        if dt is None:
            own[scenario] = f
        ref = own.get(scenario)
        diff = float(np.max(np.abs(f.channels["z_piezo"] - ref.channels["z_piezo"]))) if dt is not None and ref else None
        rows.append({"scenario": scenario, "dt": f.meta["dt"], "pixels": [128, lines], "line_rate_hz": 1000.0,
                     "wall_s": wall, "steps": f.meta["steps"], "integrator": model.scenarios[scenario].options.integrator,
                     "rms_height_error_m": f.metrics["rms_height_error"], "step_height_m": f.metrics.get("step_height"),
                     "z_piezo_diff_to_own_dt_m": diff})
    return rows


def _fmt(v, spec):
    return "–" if v is None else format(v, spec)


def render(results: dict) -> str:
    m = results["machine"]
    out = [
        "# afmgen benchmark",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['platform']}; Python {m['python']}, numpy {m['numpy']}, "
        f"scipy {m['scipy']}, CasADi {m['casadi']}; {m['cc']} ({m['cflags']}).",
        f"Medians of {results['repeats']} runs. Zero reference, Table 3.2 start. Produced by `make bench`"
        f"{' (--quick)' if results['quick'] else ''}; see afmgen/tools/bench.py for what each row measures.",
        "",
    ]
    if results.get("first_run") is not None:
        out += render_first_run(results["first_run"])
    gen = results.get("generate_command")
    if gen is not None:
        out += ["`afmgen generate`, all scenarios, fresh process: "
                + (f"{gen['wall_s']:.2f} s (median of {gen['repeats']})." if gen["wall_s"] is not None else gen["note"]), ""]
    for sc in results["scenarios"]:
        b = sc["build"]
        out += [f"## {sc['scenario']} (dt = {sc['dt']:g} s, row 1 = generated {sc['default_integrator']})", "",
                f"Printing the described scenario's files {b['generate_s']:.2f} s, compilation {b['compile_s']:.2f} s, "
                f"cached rebuild {b['cached_rebuild_s'] * 1e3:.1f} ms.", "",
                "| method | steps | ns/step | wall [s] | ratio to row 1 | peak Python heap [kB] | tip diff to row 1 [m] "
                "| tip diff to reference [m] | note |",
                "|---|---|---|---|---|---|---|---|---|"]
        for r in sc["rows"]:
            if "wall_s" not in r:
                out.append(f"| {r['method']} | | | | | | | | {r['note']} |")
                continue
            mem = None if r["peak_python_heap_bytes"] is None else r["peak_python_heap_bytes"] / 1e3
            out.append(
                f"| {r['method']} | {r['steps']} | {r['ns_per_step']:.4g} | {r['wall_s']:.3g} | {r['ratio_to_row1']:.3g} | "
                f"{_fmt(mem, '.1f')} | {_fmt(r['tip_diff_to_row1_m'], '.2e')} | {r['tip_diff_to_reference_m']:.2e} | {r['note']} |"
            )
        out.append("")
    sc_rows = results.get("scan")
    if sc_rows:
        out += ["## afmgen scan (step sample, gap mode, 60 nm frame, 1 kHz lines, after 5 ms settling)", "",
                "| scenario | integrator, step dt [s] | pixels | steps | wall [s] | RMS height error [m] | step height [m] "
                "| max z-piezo difference to the scenario's own dt [m] |",
                "|---|---|---|---|---|---|---|---|"]
        for r in sc_rows:
            out.append(f"| {r['scenario']} | {r['integrator']}, {r['dt']:.3g} | {r['pixels'][0]} x {r['pixels'][1]} | "
                       f"{r['steps']} | {r['wall_s']:.2f} | {r['rms_height_error_m']:.3g} | "
                       f"{_fmt(r['step_height_m'], '.5g')} | {_fmt(r['z_piezo_diff_to_own_dt_m'], '.2e')} |")
        out.append("")
    sw = results.get("sweep")
    if sw is not None:
        w = sw["wall_s"]
        out += [f"## afmgen sweep ({sw['runs']} runs of nonlinear control, {sw['t_end_s'] * 1e3:g} ms each, "
                f"{sw['variants']} A_H values x {sw['variants']} initial heights)", "",
                "| executor | wall [s] | note |", "|---|---|---|",
                f"| local default, cold build cache | {w['cold']:.2f} | one design and compilation per A_H value, on the workers |",
                f"| local default ({sw['cores']} processes) | {w['local']:.2f} | warm cache |",
                f"| Dask LocalCluster, 2 workers | {w['local:2']:.2f} | cluster start included; overhead "
                f"{sw['dask_overhead'] * 100:+.1f} % of the local default |",
                f"| Dask LocalCluster, 1 worker | {w['local:1']:.2f} | 1 -> 2 workers: {sw['scaling_1_to_2']:.2f}x faster |",
                "", f"The three warm datasets are {'identical' if sw['identical'] else 'NOT identical'}.", ""]
    for key in ("ensemble", "ensemble_avx2"):
        en = results.get(key)
        if en is None:
            continue
        target = f"-march={en.get('march', 'native')}, {en.get('vector_bits', '?')}-bit vectors"
        out += [f"## Ensemble ({en['n']} trajectories of {en['scenario']} in one call, {en['integrator']}, dt = "
                f"{en['dt']:g} s, {en['steps']} steps, one core, best of {en['repeats']}; built for {target})", "",
                "| loop | steps/s (trajectory steps) |", "|---|---|",
                f"| single trajectory, <p>_simulate | {en['single_steps_per_s']:.3e} |",
                f"| ensemble, <p>_simulate_many | {en['ensemble_steps_per_s']:.3e} |", "",
                f"Speed-up {en['speedup']:.2f}x; each of the {en['checked']} trajectories checked equals its single run "
                f"{'bit for bit' if en['bitwise'] else 'NOT bit for bit'} (final state and peaks).", ""]
    return "\n".join(out)


@contextlib.contextmanager
def _env(name: str, value: str):
    """The environment variable ``name`` set to ``value`` inside the block (restored after)."""
    old = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = old


def main(quick: bool = False, out_dir: Path | None = None) -> dict:
    model = load_model()
    out_dir = Path(out_dir) if out_dir else BENCH_DIR
    results = {"machine": machine(), "quick": quick, "repeats": 1 if quick else 3, "scenarios": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k, scenario in enumerate(model.scenarios):
            print(f"[{k + 1}/{len(model.scenarios)}] {scenario} ...", file=sys.stderr, flush=True)
            d = Path(tmp) / scenario
            d.mkdir()
            results["scenarios"].append(bench_scenario(model, scenario, quick, d))
        results["generate_command"] = generate_command(Path(tmp), results["repeats"])
        print("first run ...", file=sys.stderr, flush=True)
        results["first_run"] = first_run(3 if quick else 7)
        print("scan ...", file=sys.stderr, flush=True)
        results["scan"] = bench_scan(model, quick)
        print("sweep ...", file=sys.stderr, flush=True)
        sweep_dir = Path(tmp) / "sweep"
        sweep_dir.mkdir()
        results["sweep"] = bench_sweep(model, quick, sweep_dir)
        print("ensemble ...", file=sys.stderr, flush=True)
        results["ensemble"] = bench_ensemble(model, quick)
        with _env(ENSEMBLE_MARCH_ENV, "haswell"):  # AVX2 without AVX-512, as on many servers (x86 only)
            results["ensemble_avx2"] = bench_ensemble(model, quick) if platform.machine() in ("x86_64", "AMD64") else None
    print("work-precision ...", file=sys.stderr, flush=True)
    wp = work_precision(model, quick=quick, out_dir=out_dir)  # writes bench/work_precision_<scenario>.png
    (out_dir / "work_precision.md").write_text(render_work_precision(wp) + "\n")
    (out_dir / "results.json").write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
    text = render(results)
    (out_dir / "results.md").write_text(text + "\n")
    print(text)
    return results
