"""Work-precision benchmark: error of the tip position against wall time per simulated ms.

The convention is SciMLBenchmarks': every method solves the same closed loop from the
same start, its error is measured against a high-accuracy reference on a fixed output
grid, and error is plotted against cost. Run it alone with
``python -m afmgen.tools.work_precision [--quick] [--scenario S] [--budget S] [--core N]``
(it writes ``bench/work_precision[_<scenario>...][_quick].md`` and ``.json``, and
``bench/work_precision_<scenario>.png`` per scenario).

The run is the thesis' Table 3.2 run, ``simulate(model, scenario)`` with its defaults:
zero reference, the default x0, t_end of the model file (5 ms; ``quick`` shortens it),
output grid = the run's recorded rows (every ``dt * record_every`` s).

* Reference (:func:`reference`): state feedback, the generated C loop with the fixed-step
  dopri5 at a small step (<= 2.5e-10 s and <= half its stability bound), checked against
  scipy's DOP853 at rtol 1e-13 and against itself at half the step; output feedback,
  CasADi's cvodes at rtol 1e-13, checked against cvodes at 1e-12 and scipy's Radau at 1e-10
  (an explicit fixed step small enough for the observers' start costs minutes per ms).
  The differences are recorded and printed with the table. Kept in the derived-results
  cache.
* Error (:func:`relative_error`): max over the grid and the 3 axes of |x_t - x_t,ref| [m]
  divided by the max over the grid and axes of |x_t,ref| [m].
* Tolerances: rtol = tol and atol_i = tol * a_i (:func:`tolerance_scales`): a_i [unit of
  w_i] is the peak |w_i| of the default run for the plant states (positions ~3e-9 m,
  velocities ~1e-3 m/s). For the observer's states, whose size in the loop is set by the
  high gains (1/eps_h^k) rather than by the motion, a_i is the larger of their peak and
  the scale that balancing the loop Jacobian J (the IMEX integrator's scaling) gives them
  relative to x_t; with their peaks alone no implicit peer gets past the first few ns
  (the extended states, ~1e2 m/s^2, carry the round-off of x_t times 1/eps_h^3).
* Methods: peers (jitcode dopri5 on state feedback; scipy solve_ivp's LSODA, Radau and BDF
  stepped on the generated right-hand side through ctypes, with the exact Jacobian of the
  loop as a CasADi Function; CasADi's cvodes, whose Jacobian CasADi derives itself), and
  ours: the generated fixed-step loop for a ladder of steps dt [s] that divide the grid
  (rk4, dopri5, and imex for the observers; a dt beyond the stability bound, which
  ``simulate`` refuses, is skipped) and the adaptive integrators named in
  ``afmgen.modelfile.facts.ADAPTIVE`` when there are any.
* Timing: wall time [s] per simulated ms, the median of 3 runs when one run is below 2 s,
  every method in this process, pinned to one core. A run whose cost would exceed the
  budget (60 s; an estimate from the previous dt, or from a pilot over a twentieth of the
  horizon for cvodes, or a clock stop inside the right-hand side) is not waited for: its
  row says so.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from afmgen.design.description import describe
from afmgen.errors import InputError, SimulationFault
from afmgen.paths import REPO_ROOT
from afmgen.run.build import cache_key
from afmgen.run.derived import cached
from afmgen.run.runtime import reference_parameters, saturation_bound, simulate, simulator, stable_step
from afmgen.modelfile import ModelFile, facts, load_model

BENCH_DIR = REPO_ROOT / "bench"
TOLERANCES = tuple(10.0 ** -k for k in range(4, 11))  # rtol of every tolerance-controlled method
RATIO_TOLERANCES = tuple(10.0 ** -k for k in range(6, 11))  # accuracy targets of the ratio table
OBSERVER_SCENARIOS_RATIO_TOL = 1e-6  # relative accuracy of the Radau / default-IMEX comparison
RESOLVED = 3.0  # an error below RESOLVED x the reference's check differences is not resolved
BUDGET_S = 60.0  # s: a run predicted to take longer is skipped
QUICK_T_END = 2e-4  # s: horizon of --quick
QUICK_BUDGET_S = 10.0
# steps per grid interval of the fixed-step ladder: dt = grid / N
LADDER = (5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10_000, 20_000)
PEER_PREFIXES = ("jitcode", "scipy", "cvodes")
REFERENCE_STEPS = (2000, 5000, 10_000, 20_000)  # grid / dt of the reference's dopri5
REFERENCE_VERSION = "3"  # bump when the reference's methods change (the cache key)


def relative_error(x_t: np.ndarray, x_ref: np.ndarray) -> float:
    """max over rows and axes of |x_t - x_ref| divided by max over rows and axes of |x_ref|
    (both (N, 3) arrays in m, on the same grid): the error relative to the peak."""
    x_t, x_ref = np.asarray(x_t, dtype=float), np.asarray(x_ref, dtype=float)
    if x_t.shape != x_ref.shape:
        raise ValueError(f"relative_error: shapes differ, {x_t.shape} vs {x_ref.shape}")
    peak = float(np.max(np.abs(x_ref)))
    if not peak > 0:
        raise ValueError("relative_error: the reference is identically zero")
    return float(np.max(np.abs(x_t - x_ref))) / peak


def is_peer(method: str) -> bool:
    """A peer's row (jitcode, scipy, cvodes), as opposed to the generated loop's."""
    return method.startswith(PEER_PREFIXES)


def adaptive_methods() -> tuple[str, ...]:
    """Names of the generated loop's adaptive integrators, when the spec has any."""
    return tuple(getattr(facts, "ADAPTIVE", ()))


def _one_core(core: int | None = None):
    """Pin this process to one core (``core``, else the first it may use); returns the
    previous set (None where the platform cannot pin)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    old = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(old) if core is None else core})
    return old


class _Budget(Exception):
    """A run went over its wall-time budget."""


class Case:
    """One scenario's Table 3.2 run, prepared for every method: the compiled loop, the
    run-time parameters p, x0, the output grid t [s] and the tolerance scales a."""

    def __init__(self, model: ModelFile, scenario: str, t_end: float | None = None):
        self.model, self.scenario = model, scenario
        self.desc = describe(model, scenario)
        opts = self.desc.scenario.options
        self.dt, self.record_every, self.integrator = opts.dt, opts.record_every, opts.integrator
        self.t_end = opts.t_end if t_end is None else t_end
        self.h_grid = self.dt * self.record_every  # s between rows
        self.n_rows = int(round(self.t_end / self.h_grid)) + 1
        self.t_end = (self.n_rows - 1) * self.h_grid
        self.grid = np.arange(self.n_rows) * self.h_grid
        self.observer = self.desc.scenario.observer
        u_max = saturation_bound(model, "zero") if self.observer else np.full(3, np.inf)
        self.p = reference_parameters(model, "zero", u_max)
        self.x0 = self.desc.x0.copy()
        self.n_w = self.desc.loop.n_w
        self.sim, _ = simulator(model, scenario)
        self._jac = None
        default = simulate(model, scenario, t_end=self.t_end)
        self.a = tolerance_scales(default.x, self.desc.loop.J, self.desc.loop.n_w - self.desc.loop.n_o
                                  - self.desc.loop.n_a - self.desc.loop.n_s, self.desc.loop.n_o)

    def rhs(self, t, w):
        return self.sim.rhs(t, w, self.p)

    def jac(self, t, w):
        """dw/dt's Jacobian (n_w x n_w) [1/s, mixed units] at (t, w): the exact CasADi Jacobian."""
        if self._jac is None:
            import casadi as cs  # noqa: PLC0415

            t_s, w_s = cs.SX.sym("t"), cs.SX.sym("w", self.n_w)
            f = self.desc.loop.functions["rhs"](t_s, w_s, cs.DM(self.p))
            self._jac = cs.Function("wp_jac", [t_s, w_s], [cs.densify(cs.jacobian(f, w_s))])
        return np.array(self._jac(t, w))


def tolerance_scales(rows: np.ndarray, J: np.ndarray, n_plant: int, n_obs: int) -> np.ndarray:
    """a (n_w,): the per-component scale of atol = tol * a [unit of w_i]. Plant states:
    their peak |w_i| over ``rows`` (a run's recorded states, (N, n_w)). Observer states
    (the n_obs after the plant's): the larger of their peak and their scale in the
    balanced loop Jacobian J (scipy's matrix_balance, no permutation) relative to x_t,
    a_i = b_i * a_xt / b_xt, axis by axis. Other states (an amplifier): their peak. A
    scale that comes out 0 is 1."""
    import scipy.linalg as sla  # noqa: PLC0415

    a = np.max(np.abs(rows), axis=0).astype(float)
    a[0:n_plant] = np.where(a[0:n_plant] > 0, a[0:n_plant], 1.0)
    if n_obs:
        _, (b, _) = sla.matrix_balance(J, permute=False, separate=True)
        k = np.arange(n_plant, n_plant + n_obs)
        axis = (k - n_plant) % 3
        a[k] = np.maximum(a[k], b[k] * a[axis] / b[axis])
    return np.where(a > 0, a, 1.0)  # a state that never moves: scale 1 (atol 0 would ask for relative error only)


def _median_wall(fn, repeats: int):
    """(median wall time [s], last output) of ``fn`` over 1 run, or ``repeats`` when the
    first run takes less than 2 s."""
    t0 = time.perf_counter()
    out = fn()
    walls = [time.perf_counter() - t0]
    if walls[0] < 2.0:
        for _ in range(repeats - 1):
            t0 = time.perf_counter()
            out = fn()
            walls.append(time.perf_counter() - t0)
    return statistics.median(walls), out


# ---------------------------------------------------------------- the solvers

ADAPTIVE_MAX_STEPS = 50_000_000


def run_generated(case: Case, integrator: str, dt: float | None = None, tol: float | None = None):
    """x_t (N, 3) [m] on the grid and steps of the generated loop: fixed step dt, or an
    adaptive integrator at rtol = tol (atol left to the integrator)."""
    if tol is not None:
        # a step budget in place of the time budget (about 1 us per step): a run that cannot
        # meet the tolerance stops with "step budget exhausted" instead of running for hours
        res = simulate(case.model, case.scenario, t_end=case.t_end, integrator=integrator, rtol=tol, atol=None,
                       max_steps=ADAPTIVE_MAX_STEPS)
        x_t = res.x_t
        if res.t.shape != case.grid.shape or np.max(np.abs(res.t - case.grid)) > 1e-6 * case.h_grid:
            x_t = np.column_stack([np.interp(case.grid, res.t, res.x_t[:, i]) for i in range(3)])
        return x_t, res.steps
    n = int(round(case.h_grid / dt))
    res = simulate(case.model, case.scenario, t_end=case.t_end, dt=dt, integrator=integrator, record_every=n)
    return res.x_t, res.steps


def run_scipy(case: Case, method: str, tol: float, budget_s: float, a: np.ndarray | None = None):
    """scipy's OdeSolver ``method`` stepped to t_end with dense output on the grid (what
    solve_ivp does, counting the accepted steps): (x_t (N, 3) m, steps, RHS calls)."""
    from scipy import integrate  # noqa: PLC0415

    a = case.a if a is None else a
    stop = time.perf_counter() + budget_s
    calls = [0]

    def f(t, w):
        calls[0] += 1
        if time.perf_counter() > stop:
            raise _Budget(t)
        return case.sim.rhs(t, w, case.p)

    kw = {"jac": case.jac} if method in ("Radau", "BDF", "LSODA") else {}
    solver = getattr(integrate, method)(f, 0.0, case.x0, case.t_end, rtol=tol, atol=tol * a, **kw)
    out = np.empty((case.n_rows, 3))
    out[0] = case.x0[0:3]
    k, steps = 1, 0
    while solver.status == "running":
        msg = solver.step()
        if solver.status == "failed":
            raise RuntimeError(f"{method}: {msg} at t = {solver.t:.4g} s")
        steps += 1
        j = k
        while j < case.n_rows and case.grid[j] <= solver.t:
            j += 1
        if j > k:
            out[k:j] = solver.dense_output()(case.grid[k:j])[0:3].T
            k = j
    return out, steps, calls[0]


def run_cvodes(case: Case, tol: float, t_end: float | None = None, a: np.ndarray | None = None):
    """CasADi's cvodes (BDF, Newton with CasADi's exact Jacobian) on the loop's CasADi
    right-hand side with p fixed, in the scaled states y = w / a (so abstol = reltol = tol
    means atol_i = tol * a_i), output on the grid up to ``t_end``: (x_t (M, 3) m, steps)."""
    import casadi as cs  # noqa: PLC0415

    a = case.a if a is None else a
    t_end = case.t_end if t_end is None else t_end
    grid = case.grid[case.grid <= t_end * (1 + 1e-12)]
    t, y = cs.SX.sym("t"), cs.SX.sym("y", case.n_w)
    ode = case.desc.loop.functions["rhs"](t, y * cs.DM(a), cs.DM(case.p)) / cs.DM(a)
    F = cs.integrator("wp_cvodes", "cvodes", {"x": y, "t": t, "ode": ode}, 0.0, list(grid[1:]),
                      {"abstol": tol, "reltol": tol, "max_num_steps": 10**9})
    xf = np.array(F(x0=case.x0 / a)["xf"]).T * a
    return np.vstack([case.x0[None, 0:3], xf[:, 0:3]]), int(F.stats().get("nsteps", 0))


def jitcode_ode(case: Case):
    """The state-feedback loop for jitcode (symengine -> C), compiled once, in the scaled
    states y = w / a (scipy's dopri5 takes one atol for all components; abstol = tol
    in y is atol_i = tol * a_i in w): (ode, compile s)."""
    import jitcode  # noqa: PLC0415

    from afmgen.physics.model import f_ts, plant_vector  # noqa: PLC0415

    K = case.desc.law_gains
    axes, tip = case.desc.axes, case.desc.tip
    a = case.a[0:12]
    y = [float(a[i]) * jitcode.y(i) for i in range(12)]
    z = ([axes[i].k_t * (y[6 + i] - y[i]) for i in range(3)]
         + [axes[i].eps * axes[i].k_t * (y[9 + i] - y[3 + i]) for i in range(3)])
    F = [0, 0, f_ts(y[2], tip)]
    u = [sum(K[i, j] * v for j, v in enumerate(y[0:6] + z + F)) for i in range(3)]
    t0 = time.perf_counter()
    f = plant_vector(axes, y, u, F)
    ode = jitcode.jitcode([f[i] / float(a[i]) for i in range(12)], verbose=False)
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):  # its setup() reads the cwd
        ode.compile_C(extra_compile_args=["-O2", "-ffp-contract=off"], verbose=False)
    return ode, time.perf_counter() - t0


def run_jitcode(case: Case, ode, tol: float, budget_s: float):
    """jitcode's dopri5 (scipy's ``ode``) at rtol = tol, atol = tol * a, on the grid."""
    a = case.a[0:3]
    ode.set_integrator("dopri5", rtol=tol, atol=tol, nsteps=10**9)
    ode.set_initial_value(case.x0[0:12] / case.a[0:12], 0.0)
    out = np.empty((case.n_rows, 3))
    out[0] = case.x0[0:3]
    stop = time.perf_counter() + budget_s
    for k in range(1, case.n_rows):
        out[k] = ode.integrate(case.grid[k])[0:3] * a
        if k % 64 == 0 and time.perf_counter() > stop:
            raise _Budget(case.grid[k])
    return out


# ---------------------------------------------------------------- the reference

def reference_step(case: Case) -> float:
    """dt [s] of the reference's fixed-step dopri5: grid / N for the smallest N of
    REFERENCE_STEPS with dt <= 2.5e-10 s and dt <= half the dopri5 stability bound."""
    h_max, _ = stable_step(case.desc, "dopri5")
    limit = min(2.5e-10, 0.5 * h_max) * (1 + 1e-9)  # grid / N is 2.5e-10 s up to rounding
    return next(case.h_grid / n for n in REFERENCE_STEPS if case.h_grid / n <= limit)


def reference(case: Case, quiet: bool = False) -> dict:
    """The reference x_t on the grid and how well it is known: ``x_t`` (N, 3) m of
    ``methods[0]`` and ``mutual``, the relative error against it of the checks. State
    feedback: the generated dopri5 at :func:`reference_step` (``dt_s``), checked by scipy's
    DOP853 at rtol 1e-13 and by itself at half the step. Output feedback: cvodes at rtol
    1e-13, checked by cvodes at 1e-12 and by scipy's Radau at 1e-10 with the CasADi
    Jacobian (the fixed-step dopri5 below its stability bound, 5e-11 s on combined-hgo,
    is 6e-7 off at the observers' saturated start, and 2.5e-11 s costs 20 s per ms). Kept in the derived-results cache, keyed by the description, the
    horizon, the grid and REFERENCE_VERSION."""
    key = [cache_key(case.desc), "work_precision_reference", REFERENCE_VERSION, repr(case.t_end), repr(case.h_grid)]

    def compute():
        t0 = time.perf_counter()
        mutual = {}
        if case.observer is None:
            dt = reference_step(case)
            _log(quiet, f"  reference: generated dopri5, dt = {dt:.3g} s")
            first = run_generated(case, "dopri5", dt=dt)[0]
            name = f"generated dopri5, dt = {dt:.4g} s"
            _log(quiet, "  reference: scipy DOP853, rtol 1e-13")
            mutual["scipy DOP853, rtol 1e-13"] = relative_error(run_scipy(case, "DOP853", 1e-13, np.inf)[0], first)
            _log(quiet, f"  reference: generated dopri5, dt = {dt / 2:.3g} s")
            mutual[f"generated dopri5, dt = {dt / 2:.4g} s"] = relative_error(
                run_generated(case, "dopri5", dt=dt / 2)[0], first)
        else:
            dt = None
            _log(quiet, "  reference: cvodes, rtol 1e-13")
            first = run_cvodes(case, 1e-13)[0]
            name = "cvodes, rtol 1e-13"
            _log(quiet, "  reference: cvodes, rtol 1e-12")
            mutual["cvodes, rtol 1e-12"] = relative_error(run_cvodes(case, 1e-12)[0], first)
            _log(quiet, "  reference: scipy Radau, rtol 1e-10")
            mutual["scipy Radau, rtol 1e-10, CasADi Jacobian"] = relative_error(
                run_scipy(case, "Radau", 1e-10, np.inf)[0], first)
        return {"x_t": first.tolist(), "methods": [name, *mutual], "dt_s": dt, "mutual": mutual,
                "wall_s": time.perf_counter() - t0}

    ref = cached(key, compute)
    ref["x_t"] = np.asarray(ref["x_t"], dtype=float)
    return ref


# ---------------------------------------------------------------- the benchmark

def _row(case, method, error, wall, steps, tol=None, dt=None, note=""):
    per_ms = None if wall is None else wall / (case.t_end * 1e3)
    return {"scenario": case.scenario, "method": method, "tol": tol, "dt_s": dt, "error": error,
            "wall_s_per_ms": per_ms, "steps": steps, "note": note}


def _log(quiet, text):
    if not quiet:
        print(text, file=sys.stderr, flush=True)


def _pilot_per_step(case: Case, integ: str, dt: float, record_every: int) -> float:
    """Seconds per step of the generated ``integ`` at ``dt``, from a pilot run over a fiftieth of the horizon."""
    t0 = time.perf_counter()
    simulate(case.model, case.scenario, t_end=case.t_end / 50, dt=dt, integrator=integ, record_every=record_every)
    return (time.perf_counter() - t0) / max(1, int(round(case.t_end / 50 / dt)))


def _ladder_rows(case: Case, integ: str, ref: dict, budget_s: float, repeats: int, quiet: bool) -> tuple[list, list]:
    """Rows of the generated fixed-step ``integ`` over the ladder of dt, and the dt it skipped (and why)."""
    rows, skipped = [], []
    h_max, _ = stable_step(case.desc, integ)
    per_step = None  # s per step measured on the last dt
    for n in LADDER:
        dt = case.h_grid / n
        if dt > h_max:
            skipped.append(f"{integ} dt = {dt:.3g} s (stability bound {h_max:.3g} s)")
            continue
        steps = int(round(case.t_end / dt))
        if per_step is None:
            per_step = _pilot_per_step(case, integ, dt, n)
        if per_step * steps > budget_s:
            rows.append(_row(case, f"generated {integ}", None, None, steps, dt=dt,
                             note=f"not run: estimated {per_step * steps:.0f} s > budget {budget_s:g} s"))
            break
        _log(quiet, f"  generated {integ}, dt = {dt:.3g} s")
        try:
            wall, (x, steps) = _median_wall(lambda integ=integ, dt=dt: run_generated(case, integ, dt=dt), repeats)
        except InputError as exc:  # beyond the stability bound: refused by simulate
            skipped.append(f"{integ} dt = {dt:.3g} s ({exc})")
            continue
        except SimulationFault as exc:
            rows.append(_row(case, f"generated {integ}", None, None, None, dt=dt, note=f"fault: {exc}"))
            continue
        per_step = wall / steps
        same = integ == "dopri5" and ref["dt_s"] is not None and abs(dt - ref["dt_s"]) <= 1e-9 * dt
        rows.append(_row(case, f"generated {integ}", None if same else relative_error(x, ref["x_t"]), wall, steps, dt=dt,
                         note="the reference run itself" if same else ""))
    return rows, skipped


def _adaptive_rows(case: Case, x_ref: np.ndarray, tolerances, repeats: int, quiet: bool) -> list[dict]:
    """Rows of the generated adaptive methods (those for the scenario's loop) at every tolerance."""
    rows = []
    for name in adaptive_methods():
        if case.observer is not None and not facts.INTEGRATOR[name].observers:
            continue  # a method for state-feedback loops only (auto)
        for tol in tolerances:
            _log(quiet, f"  generated {name}, tol {tol:g}")
            try:
                wall, (x, steps) = _median_wall(lambda name=name, tol=tol: run_generated(case, name, tol=tol), repeats)
            except (InputError, SimulationFault) as exc:
                rows.append(_row(case, f"generated {name}", None, None, None, tol=tol, note=f"failed: {exc}"))
                continue
            rows.append(_row(case, f"generated {name}", relative_error(x, x_ref), wall, steps, tol=tol))
    return rows


def _jitcode_rows(case: Case, x_ref: np.ndarray, tolerances, budget_s: float, repeats: int, quiet: bool) -> list[dict]:
    """Rows of jitcode's dopri5 at every tolerance up to the first over budget (state-feedback loops only)."""
    if case.observer is not None:
        return [_row(case, "jitcode dopri5", None, None, None,
                     note="not built: the existing bench writes jitcode's loop for state feedback only")]
    try:
        ode, compile_s = jitcode_ode(case)
    except ImportError:
        return [_row(case, "jitcode dopri5", None, None, None, note="jitcode not installed")]
    rows = []
    for tol in tolerances:
        _log(quiet, f"  jitcode dopri5, tol {tol:g}")
        try:
            wall, x = _median_wall(lambda tol=tol: run_jitcode(case, ode, tol, budget_s), repeats)
        except _Budget as exc:
            rows.append(_row(case, "jitcode dopri5", None, None, None, tol=tol,
                             note=f"stopped at budget {budget_s:g} s, t = {exc.args[0]:.3g} s"))
            break
        rows.append(_row(case, "jitcode dopri5", relative_error(x, x_ref), wall, None, tol=tol,
                         note=f"compilation {compile_s:.1f} s, not timed"))
    return rows


def _scipy_rows(case: Case, x_ref: np.ndarray, tolerances, budget_s: float, repeats: int, quiet: bool) -> list[dict]:
    """Rows of scipy's LSODA, Radau and BDF at every tolerance up to each one's first over budget."""
    rows = []
    for method in ("LSODA", "Radau", "BDF"):
        for tol in tolerances:
            _log(quiet, f"  scipy {method}, tol {tol:g}")
            try:
                wall, (x, steps, calls) = _median_wall(lambda m=method, tol=tol: run_scipy(case, m, tol, budget_s),
                                                       repeats)
            except _Budget as exc:
                rows.append(_row(case, f"scipy {method}", None, None, None, tol=tol,
                                 note=f"stopped at budget {budget_s:g} s, t = {exc.args[0]:.3g} s of {case.t_end:g} s"))
                break  # tighter tolerances cost more
            except RuntimeError as exc:
                rows.append(_row(case, f"scipy {method}", None, None, None, tol=tol, note=str(exc)))
                continue
            rows.append(_row(case, f"scipy {method}", relative_error(x, x_ref), wall, steps, tol=tol, note=f"{calls} RHS calls"))
    return rows


def _cvodes_rows(case: Case, x_ref: np.ndarray, tolerances, budget_s: float, repeats: int, quiet: bool) -> list[dict]:
    """Rows of CVODES at every tolerance up to the first whose pilot over 1/20 of the horizon predicts over budget."""
    rows = []
    for tol in tolerances:
        _log(quiet, f"  cvodes, tol {tol:g}")
        pilot_t = case.t_end / 20
        t0 = time.perf_counter()
        run_cvodes(case, tol, t_end=pilot_t)
        estimate = 20 * (time.perf_counter() - t0)
        if estimate > budget_s:
            rows.append(_row(case, "cvodes", None, None, None, tol=tol,
                             note=f"not run: estimated {estimate:.0f} s from the first 1/20 > budget {budget_s:g} s"))
            break
        wall, (x, steps) = _median_wall(lambda tol=tol: run_cvodes(case, tol), repeats)
        rows.append(_row(case, "cvodes", relative_error(x, x_ref), wall, steps, tol=tol))
    return rows


def bench_scenario(model: ModelFile, scenario: str, quick: bool = False, budget_s: float | None = None,
                   tolerances=TOLERANCES, quiet: bool = False) -> dict:
    """Rows of every method on ``scenario`` (see the module docstring) and its reference."""
    budget_s = (QUICK_BUDGET_S if quick else BUDGET_S) if budget_s is None else budget_s
    repeats = 1 if quick else 3
    case = Case(model, scenario, QUICK_T_END if quick else None)
    ref = reference(case, quiet)
    x_ref = ref["x_t"]
    rows, skipped = [], []
    for integ in ["rk4", "dopri5"] + (["imex"] if case.observer else []):
        integ_rows, integ_skipped = _ladder_rows(case, integ, ref, budget_s, repeats, quiet)
        rows += integ_rows
        skipped += integ_skipped
    rows += _adaptive_rows(case, x_ref, tolerances, repeats, quiet)
    rows += _jitcode_rows(case, x_ref, tolerances, budget_s, repeats, quiet)
    rows += _scipy_rows(case, x_ref, tolerances, budget_s, repeats, quiet)
    rows += _cvodes_rows(case, x_ref, tolerances, budget_s, repeats, quiet)
    return {"scenario": scenario, "t_end_s": case.t_end, "grid_s": case.h_grid, "rows": rows, "skipped": skipped,
            "default": {"integrator": case.integrator, "dt_s": case.dt},
            "reference": {k: v for k, v in ref.items() if k != "x_t"} | {"peak_x_t_m": float(np.max(np.abs(x_ref)))},
            "atol_scale": case.a.tolist(), "budget_s": budget_s}


def resolution(ref: dict) -> float:
    """The largest relative difference of the reference's checks to it (``ref["mutual"]``)."""
    return max(ref["mutual"].values()) if ref["mutual"] else 0.0


def _fastest(rows, pred):
    ok = [r for r in rows if r["error"] is not None and r["wall_s_per_ms"] is not None and pred(r)]
    return min(ok, key=lambda r: r["wall_s_per_ms"]) if ok else None


def _setting(r) -> str:
    if r is None or (r["dt_s"] is None and r["tol"] is None):
        return "–"
    return f"dt {r['dt_s']:.3g} s" if r["dt_s"] is not None else f"tol {r['tol']:.0e}"


def ratios(scenarios: list[dict]) -> list[dict]:
    """Speed ratios per scenario (each entry of ``scenarios`` has ``scenario`` and
    ``rows``). For every accuracy target eps in RATIO_TOLERANCES: ``generated`` = the
    fastest generated-loop run with error <= eps, ``peer`` = the fastest peer run with an
    error equal to or below that run's, ``ratio`` = generated time / peer time (below 1:
    the generated loop is faster; None when either is missing). For the output-feedback
    scenarios, at eps = 1e-6 also against scipy Radau (the fastest Radau run with error
    <= 1e-6, ``ratio`` = generated / Radau) and against the generated imex at the model
    file's default dt (``ratio`` = generated / imex, whatever the imex run's error)."""
    out = []
    for sc in scenarios:
        rows = sc["rows"]
        for eps in RATIO_TOLERANCES:
            g = _fastest(rows, lambda r, eps=eps: not is_peer(r["method"]) and r["error"] <= eps)
            p = _fastest(rows, lambda r, g=g: is_peer(r["method"]) and r["error"] <= g["error"]) if g else None
            out.append({"scenario": sc["scenario"], "kind": "fastest peer", "accuracy": eps, "generated": g,
                        "peer": p, "ratio": g["wall_s_per_ms"] / p["wall_s_per_ms"] if g and p else None})
        default = sc.get("default")
        if default and any(r["method"] == "generated imex" for r in rows):
            eps = OBSERVER_SCENARIOS_RATIO_TOL
            g = _fastest(rows, lambda r: not is_peer(r["method"]) and r["error"] <= eps)
            radau = _fastest(rows, lambda r: r["method"] == "scipy Radau" and r["error"] <= eps)
            imex = _fastest(rows, lambda r: r["method"] == "generated imex"
                            and r["dt_s"] is not None and abs(r["dt_s"] - default["dt_s"]) <= 1e-9 * default["dt_s"])
            for kind, p in (("scipy Radau", radau), ("generated imex at the default dt", imex)):
                out.append({"scenario": sc["scenario"], "kind": kind, "accuracy": eps, "generated": g, "peer": p,
                            "ratio": g["wall_s_per_ms"] / p["wall_s_per_ms"] if g and p else None})
    return out


def _e(v, spec=".2e"):
    return "–" if v is None else format(v, spec)


def render_work_precision(results: dict) -> str:
    """The markdown of a :func:`work_precision` result: per scenario the reference and its
    agreement, every row, then the ratio table."""
    out = ["# Work-precision benchmark", "",
           "Error: max over the output grid and the 3 axes of |x_t - x_t,ref| over the peak |x_t,ref|. Time: wall "
           "seconds per simulated ms (median of 3 runs when one run is below 2 s), one process on one core. "
           "Tolerance-controlled methods: rtol = tol, atol_i = tol a_i (afmgen/tools/work_precision.py). "
           f"Produced by `python -m afmgen.tools.work_precision{' --quick' if results.get('quick') else ''}`.", ""]
    for sc in results["scenarios"]:
        ref = sc["reference"]
        mutual = "; ".join(f"{m}: {v:.2e}" for m, v in ref["mutual"].items())
        errs = [r["error"] for r in sc["rows"] if r["error"] is not None]
        smallest = min(errs) if errs else None
        floor = resolution(ref)
        out += [f"## {sc['scenario']} (t_end = {sc['t_end_s'] * 1e3:g} ms, grid {sc['grid_s']:.3g} s, "
                f"default {sc['default']['integrator']} dt = {sc['default']['dt_s']:g} s)", "",
                f"Reference: {ref['methods'][0]}, peak |x_t| = {ref['peak_x_t_m']:.4g} m. Relative difference of the "
                f"checks to it: {mutual}. Smallest error reported below: {_e(smallest)}; errors below "
                f"{RESOLVED * floor:.1e} ({RESOLVED:g} x the largest check) are marked `~ref`: the reference does not "
                f"resolve them.", "",
                "| method | tol / dt | error | wall s per simulated ms | steps | note |", "|---|---|---|---|---|---|"]
        for r in sc["rows"]:
            mark = " ~ref" if r["error"] is not None and r["error"] < RESOLVED * floor else ""
            out.append(f"| {r['method']} | {_setting(r)} | {_e(r['error'])}{mark} | {_e(r['wall_s_per_ms'], '.3g')} | "
                       f"{'–' if r['steps'] is None else r['steps']} | {r['note']} |")
        if sc["skipped"]:
            out += ["", "Not run (beyond the stability bound, refused by `simulate`): " + "; ".join(sc["skipped"]) + "."]
        out.append("")
    rat = results.get("ratios") or ratios(results["scenarios"])
    out += ["## Ratios", "",
            "Generated = the fastest generated-loop run with error <= the accuracy; peer = the fastest peer run "
            "(jitcode, scipy, cvodes) with equal or smaller error; ratio = generated time / peer time (< 1: the "
            "generated loop is faster). For the observer scenarios at 1e-6 also against scipy Radau (error <= 1e-6) "
            "and against the generated imex at the model file's default dt (whatever its error).", "",
            "| scenario | against | accuracy | generated run (error, s/ms) | peer run (error, s/ms) | ratio |",
            "|---|---|---|---|---|---|"]

    def desc(r):
        return "none" if r is None else f"{r['method']} {_setting(r)} ({r['error']:.2e}, {r['wall_s_per_ms']:.3g})"

    for q in rat:
        out.append(f"| {q['scenario']} | {q['kind']} | {q['accuracy']:.0e} | {desc(q['generated'])} | "
                   f"{desc(q['peer'])} | {_e(q['ratio'], '.3g')} |")
    return "\n".join(out)


def plot(sc: dict, path: Path) -> None:
    """Log-log error against wall s per simulated ms, one line per method (dashed: the
    generated loop), and the level below which the reference does not resolve errors."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, ax = plt.subplots(figsize=(7, 5))
    methods = list(dict.fromkeys(r["method"] for r in sc["rows"]))
    for m in methods:
        pts = [(r["wall_s_per_ms"], r["error"]) for r in sc["rows"]  # in the order of tol / dt
               if r["method"] == m and r["error"] is not None and r["wall_s_per_ms"] is not None]
        if pts:
            ax.loglog(*zip(*pts), "o-" if is_peer(m) else "s--", label=m)
    floor = RESOLVED * resolution(sc["reference"])
    if floor > 0:
        ax.axhline(floor, ls=":", color="grey", label=f"{RESOLVED:g} x the reference's check difference")
    ax.set_xlabel("wall time per simulated ms [s]")
    ax.set_ylabel("max |x_t - x_t,ref| / max |x_t,ref|")
    ax.set_title(f"{sc['scenario']}: work-precision, {sc['t_end_s'] * 1e3:g} ms")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def work_precision(model: ModelFile, scenarios=None, quick: bool = False, out_dir: Path = BENCH_DIR,
                   budget_s: float | None = None, quiet: bool = False, core: int | None = None) -> dict:
    """Benchmark every scenario (or those named), write ``work_precision_<scenario>.png``
    into ``out_dir``, return {"quick", "scenarios": [{"scenario", "rows", "reference", ...}],
    "rows" (all of them), "ratios"}. Runs pinned to one core (``core``, else the first)."""
    names = list(model.scenarios) if scenarios is None else list(scenarios)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    old = _one_core(core)
    try:
        done = []
        for k, name in enumerate(names):
            _log(quiet, f"[{k + 1}/{len(names)}] {name}")
            sc = bench_scenario(model, name, quick, budget_s, quiet=quiet)
            plot(sc, out_dir / f"work_precision_{name}.png")
            done.append(sc)
    finally:
        if old is not None:
            os.sched_setaffinity(0, old)
    return {"quick": quick, "scenarios": done, "rows": [r for sc in done for r in sc["rows"]], "ratios": ratios(done)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m afmgen.tools.work_precision", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"horizon {QUICK_T_END:g} s, budget {QUICK_BUDGET_S:g} s, 1 run")
    ap.add_argument("--scenario", action="append", help="a scenario of the model file (repeatable; default: all)")
    ap.add_argument("--out", type=Path, default=BENCH_DIR, help="folder of the .md, .json and .png (default bench/)")
    ap.add_argument("--budget", type=float, help=f"s per run before it is skipped (default {BUDGET_S:g}, "
                    f"--quick {QUICK_BUDGET_S:g})")
    ap.add_argument("--core", type=int, help="the CPU core to pin to (default: the first this process may use)")
    args = ap.parse_args(argv)
    model = load_model()
    try:
        for s in args.scenario or ():
            model.scenario(s)
    except InputError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.budget is not None and not args.budget > 0:
        print(f"--budget: must be a number > 0 s, got {args.budget:g}", file=sys.stderr)
        return 2
    res = work_precision(model, args.scenario, args.quick, args.out, budget_s=args.budget, core=args.core)
    text = render_work_precision(res)
    stem = "work_precision" + "".join(f"_{s}" for s in args.scenario or ()) + ("_quick" if args.quick else "")
    (args.out / f"{stem}.md").write_text(text + "\n")
    (args.out / f"{stem}.json").write_text(json.dumps(res, indent=1, default=float) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
