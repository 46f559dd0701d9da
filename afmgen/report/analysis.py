"""Analysis stage: metrics, sweeps and the thesis' claims, measured on the generated loop.

Everything here reads results of ``afmgen.run.runtime.simulate``; sweeps run in parallel over
the local cores (a process pool) with a tqdm progress bar.
"""

from __future__ import annotations

import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from afmgen.modelfile.schema import with_changes
from afmgen.modelfile.types import ModelFile
from afmgen.errors import AfmgenError
from afmgen.design.description import describe
from afmgen.physics.model import initial_state
from afmgen.run.metrics import composite_cost, settling_time, sp_coordinates, trapezoid  # noqa: F401  (used by report, figures)
from afmgen.modelfile import facts
from afmgen.run.runtime import Result, simulate, simulator, stable_step  # noqa: F401  (simulate: used by report)

EPSILONS = (0.1, 0.05, 0.02, 0.01)


# --------------------------------------------------------------------------- parallel runs


@dataclass(frozen=True)
class Run:
    """One simulation of a sweep: a model variant, a scenario and its arguments."""

    label: str
    model: ModelFile
    scenario: str
    t_end: float
    dt: float | None = None
    x0: tuple | None = None
    record_every: int = 100


def _run_one(run: Run):
    try:
        res = simulate(run.model, run.scenario, t_end=run.t_end, dt=run.dt, record_every=run.record_every,
                       x0=None if run.x0 is None else np.array(run.x0))
        return run.label, res, None
    except AfmgenError as exc:
        return run.label, getattr(exc, "result", None), str(exc)


def run_all(runs: list[Run], workers: int | None = None, desc: str = "runs") -> dict:
    """Run simulations in parallel (one process per core), with a progress bar on stderr.
    Returns {label: (Result or None, error message or None)}."""
    from tqdm import tqdm  # noqa: PLC0415

    # build every distinct (model, scenario) once, here, before the workers start
    for key in {(r.model.sha256, r.scenario): r for r in runs}.values():
        simulator(key.model, key.scenario)
    workers = workers or os.cpu_count() or 1
    out = {}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for label, res, err in tqdm(pool.map(_run_one, runs), total=len(runs), desc=desc, file=sys.stderr,
                                    disable=not sys.stderr.isatty()):
            out[label] = (res, err)
    return out


def stable_dt(model: ModelFile, scenario: str, dt_max: float = 1e-9) -> float | None:
    """dt_max, or half the RK4 stability bound when that is smaller, to 2 digits; None
    when the linearised loop is unstable (no step is stable)."""
    h, abscissa = stable_step(describe(model, scenario), "rk4")
    if abscissa >= 0 or h <= 0:
        return None
    dt = min(dt_max, 0.5 * h)
    mag = 10 ** np.floor(np.log10(dt))
    return float(np.floor(dt / mag * 10) / 10 * mag)


# --------------------------------------------------------------------------- sweeps


def epsilon_sweep(model: ModelFile, t_end: float = 2e-3, epsilons=EPSILONS) -> dict:
    """Figs. 3.11 / 4.11: linear and nonlinear control for eps from 0.1 down to 0.01,
    with z_1,0 = 0 as in the thesis; also the near-optimality numbers J_c vs V_s(e_0)."""
    runs, unstable = [], {}
    for eps in epsilons:
        variant = with_changes(model, {("plant", "epsilon"): eps, ("initial", "z_1"): 0.0}, f"eps={eps:g}, z_1,0=0")
        for c in ("linear", "nonlinear"):
            dt = stable_dt(variant, c)
            if dt is None:  # not run: say why instead of simulating an unstable loop
                _, abscissa = stable_step(describe(variant, c), "rk4")
                unstable[f"{c}|{eps}"] = (f"not run: the linearised loop is unstable at ε = {eps:g} "
                                          f"(largest real part of its eigenvalues {abscissa:.3g} 1/s)")
            runs.append(Run(f"{c}|{eps}", variant, c, t_end, dt=dt, record_every=20))
    done = run_all([r for r in runs if r.label not in unstable], desc="epsilon sweep")
    done.update({label: (None, why) for label, why in unstable.items()})
    table = []
    for r in runs:
        res, err = done[r.label]
        c, eps = r.label.split("|")
        row = {"controller": c, "epsilon": float(eps), "dt": r.dt, "error": err}
        if res is not None and err is None:
            row["settling_s"] = [settling_time(res.t, res.e1[:, i]) for i in range(3)]
            if c == "nonlinear":
                row["J_c"], row["V_s"] = composite_cost(r.model, res)
        table.append(row)
    return {"runs": runs, "results": done, "table": table}


def region_of_attraction(model: ModelFile, heights_nm=None, laterals_nm=None, t_end: float = 1e-3,
                         controllers=("linear", "nonlinear")) -> dict:
    """Linear vs nonlinear control from Table 3.2 with the initial tip height x_tz,0
    (toward the sample down to near contact, and away) and the lateral offset x_tx,0
    varied. A run converges when no fault (jump-to-contact, divergence) stopped it and
    every axis' tip error ends within 2 % of its start, or of 1 nm if it started smaller. A run that
    fails at the model's step is repeated at 5x and then 25x smaller steps and counts as
    failed only if it fails at the smallest (``refined``: the earlier outcomes); with an
    adaptive default integrator (error-controlled) the first outcome is final.
    ``controllers``: the scenarios run (the report leaves out one it refused); the
    comparisons of the two (``linear_only_fails_nm``, ...) need both."""
    heights_nm = heights_nm if heights_nm is not None else (-1.4, -1.2, -1.0, -0.8, -0.5, 0.5, 1, 3, 10, 30, 100, 300, 1000)
    laterals_nm = laterals_nm if laterals_nm is not None else (0.0, 3.0, 30.0, 300.0, 3000.0)
    base = initial_state(model)
    runs = []
    for c in controllers:
        for h in heights_nm:
            for lat in laterals_nm:
                x0 = base.copy()
                x0[2] = h * 1e-9
                x0[8] = x0[2] + (base[8] - base[2])  # keep z_1,0 = K_t (x_p - x_t)
                x0[0] = lat * 1e-9
                x0[6] = x0[0] + (base[6] - base[0])
                runs.append(Run(f"{c}|{h}|{lat}", model, c, t_end, x0=tuple(x0), record_every=1000))
    done = run_all(runs, desc="region of attraction")

    def outcome_of(res, err):
        if err is not None:
            if "jump-to-contact" in err:
                return "contact"
            return "diverged" if ("divergence" in err or "non-finite" in err) else "failed"
        e1 = res.e1  # every axis inside 2 % of its initial error (at least of 1 nm)
        return "converged" if np.all(np.abs(e1[-1]) <= 0.02 * np.maximum(np.abs(e1[0]), 1e-9)) else "not converged"

    # The step check linearises at the origin; near contact the force's own stiffness
    # (f_ts' reaches 2.4e7 N/m at a 0.32 nm gap) makes the default step too large, so a
    # failure counts only if it persists at smaller steps.
    # An adaptive default (afmgen.modelfile.facts.ADAPTIVE) has met its tolerance already: its
    # outcome stands.
    dt0 = model.simulation.dt
    outcome = {r.label: outcome_of(*done[r.label]) for r in runs}
    refined = {}
    adaptive = all(facts.INTEGRATOR[model.scenario(c).options.integrator].adaptive for c in controllers)
    for factor in () if adaptive else (5, 25):
        retry = [Run(r.label, r.model, r.scenario, r.t_end, dt=dt0 / factor, x0=r.x0, record_every=200 * factor)
                 for r in runs if outcome[r.label] != "converged"]
        if not retry:
            break
        redone = run_all(retry, desc=f"region of attraction, dt/{factor}")
        for r in retry:
            refined.setdefault(r.label, []).append(outcome[r.label])
            outcome[r.label] = outcome_of(*redone[r.label])
    grid = {}
    for r in runs:
        c, h, lat = r.label.split("|")
        grid[(c, float(h), float(lat))] = outcome[r.label]
    refined = {tuple(k.split("|")): v for k, v in refined.items()}
    boundary = {}
    fails = {c: {h for h in heights_nm if any(grid[(c, float(h), float(lat))] != "converged" for lat in laterals_nm)}
             for c in controllers}
    for c in controllers:
        ok_heights = [h for h in heights_nm if all(grid[(c, float(h), float(lat))] == "converged" for lat in laterals_nm)]
        bad_low = [h for h in heights_nm if h < 0 and any(grid[(c, float(h), float(lat))] != "converged" for lat in laterals_nm)]
        bad_high = [h for h in heights_nm if h > 0 and any(grid[(c, float(h), float(lat))] != "converged" for lat in laterals_nm)]
        boundary[c] = {
            "converges_for_heights_nm": ok_heights,
            "lowest_converging_height_nm": min(ok_heights) if ok_heights else None,
            "highest_failing_low_height_nm": max(bad_low) if bad_low else None,
            "lowest_failing_high_height_nm": min(bad_high) if bad_high else None,
            "failing_heights_nm": sorted(fails[c]),
        }
    if {"linear", "nonlinear"} <= set(controllers):
        boundary["linear_only_fails_nm"] = sorted(fails["linear"] - fails["nonlinear"])
        boundary["nonlinear_only_fails_nm"] = sorted(fails["nonlinear"] - fails["linear"])
    return {"heights_nm": list(heights_nm), "laterals_nm": list(laterals_nm), "grid": grid, "boundary": boundary,
            "refined": refined, "dt": dt0, "dt_finest": None if adaptive else dt0 / 25, "controllers": list(controllers),
            "integrators": [model.scenario(c).options.integrator for c in controllers],
            "rtol": [model.scenario(c).options.rtol for c in controllers] if adaptive else None}


# --------------------------------------------------------------------------- accuracy of fixed-step runs

# A scenario integrated at a fixed step (no error control: the cascade's rk4, docs/integrators.md)
# is not accurate to a tolerance; its numbers are given with their spread over the step halved
# and halved again.
STEP_DIVISORS = (1, 2, 4)


def fixed_step(model: ModelFile, scenario: str) -> bool:
    """Whether the scenario's default integrator takes fixed steps (no error control)."""
    return not facts.INTEGRATOR[model.scenario(scenario).options.integrator].adaptive


def step_ladder(model: ModelFile, scenario: str, reference: str, t_end: float, record_every: int,
                base: Result | None = None) -> list[Result]:
    """The scenario's run at its step dt (``base``, if it was made already) and again at
    dt/2 and dt/4 (STEP_DIVISORS), each recording a row every ``record_every`` steps of dt
    (so at the same times: ``trajectory_distance`` compares them row by row)."""
    dt = model.scenario(scenario).options.dt
    runs = []
    for k in STEP_DIVISORS:
        if k == 1 and base is not None:
            runs.append(base)
            continue
        runs.append(simulate(model, scenario, reference=reference, t_end=t_end, dt=dt / k, record_every=record_every * k))
    return runs


def ladder_steps(runs: list[Result]) -> list[float]:
    """The steps [s] of a ``step_ladder``."""
    return [float(r.meta["dt"]) for r in runs]


def spread(values) -> np.ndarray:
    """The spread of a number over a ladder of runs: max over k of |v_k - v_0| (elementwise;
    ``values[0]`` is the number at the scenario's own step). Infinite when a value is infinite
    (not settled) in some runs but not in all."""
    v = np.asarray(values, dtype=float)
    with np.errstate(invalid="ignore"):
        d = np.abs(v[1:] - v[0])
    d = np.where(np.isnan(d), np.where(np.all(np.isinf(v), axis=0), 0.0, np.inf), d)
    return np.max(d, axis=0)


def ladder_trajectory_spread(runs: list[Result]) -> list[np.ndarray]:
    """max |x_t(dt_k) - x_t(dt_k+1)| over the run per axis, relative to the peak |x_t| of the
    finest run: one array per neighbouring pair of the ladder."""
    peak = np.maximum(np.abs(runs[-1].x_t).max(axis=0), np.finfo(float).tiny)
    return [trajectory_distance(a, b) / peak for a, b in zip(runs, runs[1:])]


def trajectory_distance(a: Result, b: Result, t_min: float = 0.0) -> np.ndarray:
    """max over t >= t_min of |x_t^a - x_t^b| per axis [m], on common recorded times."""
    ta, tb = np.round(a.t, 15), np.round(b.t, 15)
    common, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    keep = common >= t_min
    return np.max(np.abs(a.x_t[ia][keep] - b.x_t[ib][keep]), axis=0)


# "What the instrument sees": the thesis raster run as an instrument would run it. The
# measurement of the sampled runs: white noise of 1 pm on each position channel, and an
# 18-bit ADC over +-250 nm (LSB 1.9 pm); the seed makes the report reproducible.
INSTRUMENT_NOISE = {"x_t": 1e-12, "x_p": 1e-12}  # m, standard deviation
INSTRUMENT_ADC_BITS, INSTRUMENT_ADC_RANGE = 18, 2.5e-7  # bits, m
INSTRUMENT_SEED = 1


def instrument_views(model: ModelFile, t_end: float) -> list[dict]:
    """The nonlinear controller's raster run (ideal: continuous, unbounded amplifier; then
    with the model's amplifier), and the float32 firmware at the 1 MHz option (state
    feedback nonlinear, and combined-hgo) sampled with noise and ADC, over ``t_end`` [s].
    Each entry: ``label``, ``result`` (or None) and ``fault`` (the message, or "")."""
    from afmgen.design.firmware import ONE_MEGAHERTZ  # noqa: PLC0415
    from afmgen.run.firmware_loop import Adc, simulate_sampled  # noqa: PLC0415

    ideal = with_changes(model, {("amplifier", "u_max"): float("inf")}, "unbounded amplifier")
    mhz = with_changes(model, ONE_MEGAHERTZ, "1 MHz")
    adc = Adc(INSTRUMENT_ADC_BITS, INSTRUMENT_ADC_RANGE)
    runs = [
        ("ideal: continuous, unbounded amplifier", lambda: simulate(ideal, "nonlinear", reference="raster", t_end=t_end)),
        (f"continuous, amplifier +-{model.amplifier.u_max[0]:g} V",
         lambda: simulate(model, "nonlinear", reference="raster", t_end=t_end)),
    ]
    for sc in ("nonlinear", "combined-hgo"):
        if sc in model.scenarios:
            runs.append((f"firmware float32 at 1 MHz (dlqr), {sc}, noise + ADC",
                         lambda sc=sc: simulate_sampled(mhz, sc, reference="raster", t_end=t_end, float32=True,
                                                        noise=INSTRUMENT_NOISE, adc=adc, seed=INSTRUMENT_SEED)))
    out = []
    for label, run in runs:
        try:
            out.append({"label": label, "result": run(), "fault": ""})
        except AfmgenError as exc:
            out.append({"label": label, "result": getattr(exc, "result", None), "fault": str(exc)})
    return out
