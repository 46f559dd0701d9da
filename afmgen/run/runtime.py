"""Run stage: call the generated C loop once per chunk of steps and collect SI arrays.

The loop records every k-th step (decimation) in C, so a 1e8-step run needs only
1e8/k rows of memory. Long runs are cut into chunks of whole recording periods so that a
progress bar can advance; the chunking does not change the result (same steps, same
recorded rows).

The pipeline of a run: ``afmgen.run.request.resolve`` checks the arguments and fills the
defaults, :func:`run` builds the loop, drives it and collects the :class:`Result`
(``afmgen.run.result``, re-exported here).
"""

from __future__ import annotations

import importlib.util
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from afmgen import abi
from afmgen.cache import memo
from afmgen.design.safety import stability_fingerprint
from afmgen.errors import InputError, SimulationFault
from afmgen.physics.model import raster_reference, scan_reference
from afmgen.run import adaptive as ad
from afmgen.run.build import Built, cache_key, checked, ensure_built
from afmgen.run.derived import cached
from afmgen.run.record import record
from afmgen.run.request import (  # noqa: F401  (re-exported: the run stage's names before the request module)
    MAX_STEPS, REFERENCES, Described, RunRequest, check_raster_voltage, resolve, stable_step,
)
from afmgen.run.result import (  # noqa: F401  (re-exported: Result and its file, for the modules that import them here)
    META_UNITS, REFERENCE_KEYS, STATUS_TEXT, Result, amplifier_flags, amplifier_meta, check_out_path, fault_text,
    model_meta, write_npz,
)
from afmgen.modelfile import facts
from afmgen.modelfile.facts import SimStatus
from afmgen.modelfile.types import ModelFile

CHUNK_STEPS = 10_000_000
CHUNK_ROWS = 2**17  # output intervals per call of the adaptive loop (progress; the result does not depend on it
# as long as it is a multiple of 2**adaptive.ETD_UP: the exponential method's long steps never cross a call)
H_MAX_SAFETY = 0.9  # DOPRI54's largest step: this fraction of its stability bound on the linearised loop


_SIMULATORS = memo("afmgen.run.runtime.simulators")  # (library, inode, mtime) -> its loaded wrapper: no state of its own


def _load_wrapper(built: Built):
    st = os.stat(built.lib)
    key = (str(built.lib), st.st_ino, st.st_mtime_ns)
    if key not in _SIMULATORS:
        _SIMULATORS[key] = _new_wrapper(built)
    return _SIMULATORS[key]


def _new_wrapper(built: Built):
    name = f"afmgen_wrapper_{built.path.name}"
    if name in sys.modules:
        mod = sys.modules[name]
    else:
        spec = importlib.util.spec_from_file_location(name, built.wrapper)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        sys.modules[name] = mod
    return mod.Simulator(built.lib)


def reference_parameters(model: ModelFile, reference: str, u_max=(np.inf,) * 3) -> np.ndarray:
    """Run-time parameters p (``afmgen.abi.P``: amplitude_x m, line_period s, line_step_y m,
    u_max (3) V, u_amp (3) V) of a named reference, a saturation bound of the output-feedback
    law (default: none) and the amplifier's output range (``[amplifier] u_max``)."""
    ras = model.raster
    if reference == "raster":
        ref = [ras.amplitude_x, ras.line_period, ras.line_step_y]
    elif reference == "zero":
        ref = [0.0, ras.line_period, 0.0]
    else:
        raise InputError(f"--reference: must be one of {', '.join(REFERENCES)}, got {reference!r}")
    return abi.p_vector(ref, u_max, model.amplifier.u_max)


def saturation_bound(model: ModelFile, reference: str, quick_build: bool = False) -> np.ndarray:
    """u_max [V] per axis for output feedback (5.10)/(5.13): saturation_margin times the
    peak |u| of the state-feedback run of ``output_feedback.saturation_source`` (the thesis
    reads it off Fig. 4.9), same reference, the model file's default horizon and step.
    The peak is over every step of that run (the C loop's running maxima, meta
    ``peak_abs_u``), not only its recorded rows, so it does not depend on record_every.
    It is kept in the derived-results cache, keyed by the source's description
    (``quick_build``: as for :func:`simulate`, for the source's build)."""
    sec = model.output_feedback
    src = record(model, sec.saturation_source)

    def peak():
        verdict = checked(src, firmware=False)
        if not verdict.safe:  # forcing it would give no peak to read
            raise InputError(f"output_feedback.saturation_source: the observers' saturation bound (5.10) is the peak |u| "
                             f"of the {src.name} run, which cannot run: {verdict.message} (--force does not apply to it)")
        return simulate(model, src.name, reference=reference, quick_build=quick_build).meta["peak_abs_u"]

    return sec.saturation_margin * np.array(cached([cache_key(src), "peak_u_every_step", reference], peak), dtype=float)


def simulator(model: ModelFile, scenario: str):
    """The compiled closed loop of ``scenario`` (built on first use) and its build info."""
    built = ensure_built(record(model, scenario))
    return _load_wrapper(built), built


def simulate(
    model: ModelFile,
    scenario: str,
    reference: str = "zero",
    t_end: float | None = None,
    dt: float | None = None,
    integrator: str | None = None,
    record_every: int | None = None,
    x0: np.ndarray | None = None,
    progress: bool = False,
    force: bool = False,
    scan: tuple[str, np.ndarray, tuple, np.ndarray] | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    max_steps: int | None = None,
    quick_build: bool = False,
) -> Result:
    """Simulate the physical plant (2.2) in closed loop with the scenario's controller
    (and observer, for output feedback; observer states start at 0 as in the thesis).

    Defaults come from the scenario's entry and the model file's [simulation] table. A
    step beyond the method's stability bound on the linearised loop is refused
    (InputError) unless ``force``. Raises SimulationFault (carrying the truncated result)
    on a numerical fault.

    ``scan`` = (mode, grid, geometry, p) runs the imaging loop of the scenario instead
    (afmgen.imaging builds it): mode "gap" or "force", the sample's grid (3, ny, nx) and
    geometry (x0, y0, dx, dy) [m], and the run-time parameters p (frame half-size, line
    period, line step, law bound, amplifier range, settling time; ``reference`` is then
    ignored).

    An adaptive ``integrator`` (afmgen.modelfile.facts.ADAPTIVE: dopri54, etd3, auto) chooses its
    steps to meet ``rtol`` (1) and ``atol`` (m, for positions; the other states' follow
    from it, :func:`afmgen.run.adaptive.atol_vector`); ``dt`` and ``record_every`` then
    only place the rows (every record_every dt, the fixed-step rows' times), and
    ``max_steps`` bounds the trial steps. Defaults: the scenario's ``rtol``/``atol``.

    ``quick_build``: a loop not yet in the build cache is compiled unoptimised (about 0.4 s
    less to build, a few times slower to run, the same results bit for bit), for a design
    that runs once for milliseconds, e.g. each variant of a sweep (afmgen.run.build).
    """
    return run(resolve(model, scenario, reference=reference, t_end=t_end, dt=dt, integrator=integrator,
                       record_every=record_every, x0=x0, progress=progress, force=force, scan=scan, rtol=rtol,
                       atol=atol, max_steps=max_steps, quick_build=quick_build))


@dataclass(frozen=True, eq=False)
class _Loop:
    """The run objects of one continuous run: the loaded C loop, its run-time parameters
    p (afmgen.abi.P or P_SCAN), the law's bound u_max (3,) V and the imaging loop's
    surface (grid, geometry), None for a plain loop."""

    simr: object
    p_ref: np.ndarray
    u_max: np.ndarray
    surface: tuple | None


@dataclass
class _Driven:
    """What a driver hands back: the recorded parts, the final status, the accepted steps,
    the points the peaks and counts are over, their fold, the fault (t s, step, state) or
    None, and the driver's own meta."""

    parts: list
    status: int
    steps: int
    points: int
    fold: "_Folded"
    fault: dict | None
    meta: dict


def run(req: RunRequest) -> Result:
    """The continuous run of a resolved request (``afmgen.run.request.resolve``): build
    (or reuse) the loop, drive it (fixed-step or adaptive) and collect the Result;
    SimulationFault carrying the truncated result on a numerical fault."""
    wall0 = time.perf_counter()
    built = ensure_built(req.desc, force=req.force, quick=req.quick_build)
    loop = _loop(req, _load_wrapper(built))
    run0 = time.perf_counter()  # built, loaded and set up: the steps start
    r = (_run_adaptive if req.adaptive else _run_fixed)(req, loop)
    wall = time.perf_counter() - wall0
    result = _result(req, built, loop, r, wall)
    result.build_s = run0 - wall0
    if r.status != SimStatus.OK:
        f = r.fault
        result.meta["fault"] = {"t": f["t"], "step": f["step"], "state": f["state"].tolist()}
        raise SimulationFault(fault_text("simulation", r.status, f["t"], f"step {f['step']}", f["state"], req.desc.z_b),
                              result)
    return result


def _loop(req: RunRequest, simr) -> _Loop:
    if req.scan is None:
        u_max = saturation_bound(req.model, req.reference, req.quick_build) if req.observer else np.full(3, np.inf)
        return _Loop(simr, reference_parameters(req.model, req.reference, u_max), u_max, None)
    p_ref = np.asarray(req.scan[3], dtype=float)
    return _Loop(simr, p_ref, p_ref[abi.P_SCAN.slice("u_max")], (req.scan[1], req.scan[2]))


def _result(req: RunRequest, built: Built, loop: _Loop, r: _Driven, wall: float) -> Result:
    """The rows of the parts, the reference at their times and the run's meta."""
    t = np.concatenate([p["t"] for p in r.parts])
    rec = {k: np.concatenate([p[k] for p in r.parts]) for k in ("x", "u", "f_ts")}
    p_ref, f, points = loop.p_ref, r.fold, r.points
    if req.scan:  # the lateral reference of the frame; z* is the loop's own (the surface or the force loop)
        lat = scan_reference(t, *abi.reference(p_ref), p_ref[abi.P_SCAN.offset("settle")], np)
        ref = np.column_stack([lat[0], lat[1], 0 * t, lat[2], lat[3], 0 * t]) if len(t) else np.zeros((0, 6))
    else:
        ref = np.column_stack(raster_reference(t, *abi.reference(p_ref), np)) if len(t) else np.zeros((0, 6))
    desc = req.desc
    meta = {
        **model_meta(req.model, req.scenario, built.code_sha256, desc),
        "reference": req.reference if req.scan is None else f"scan ({req.scan[0]} mode)",
        "u_max": loop.u_max.tolist() if req.observer else None,
        "reference_parameters": dict(zip(REFERENCE_KEYS, abi.reference(p_ref).tolist())),
        "largest_stable_step": req.h_stable,
        "units": dict(META_UNITS),
        "dt": req.dt,
        "t_end": req.n_steps * req.dt,
        "integrator": req.integrator,
        "record_every": req.record_every,
        "steps": r.steps,
        "truncated": r.status != SimStatus.OK,
        "status": STATUS_TEXT.get(r.status, "ok"),
        # running maxima over every step (the start and each accepted step), whatever
        # record_every: peak_abs_e1 (3,) m, peak_abs_u (3,) V, peak_abs_f_ts N;
        # saturated_steps (3,): points with |u| at u_max (output feedback only);
        # saturated_fraction (3,): of the points t_0 .. t_steps (steps + 1 of them)
        "peak_abs_e1": f.e1.tolist(),
        "peak_abs_u": f.u.tolist(),
        "peak_abs_f_ts": float(f.f),
        "saturated_steps": f.saturated.tolist(),
        "saturated_fraction": (f.saturated / points).tolist(),
        # the amplifier: its range, bandwidth and slew rate, and the points beyond them
        **amplifier_meta(req.model, facts.amplifier_states(desc.loop).start if desc.loop.n_a else None, f.amp_sat, f.slewed, points),
        **r.meta,
    }
    return Result(t=t, x=rec["x"], u=rec["u"], f_ts=rec["f_ts"], ref=ref, meta=meta, wall_s=wall, steps=r.steps)


class _Folded:
    """The running maxima (|e_1| m, |u| V, |f_ts| N) and the counts per axis (law at its
    bound, command beyond the amplifier's range, slew-limited) over the calls of one run."""

    def __init__(self):
        self.e1, self.u, self.f = np.zeros(3), np.zeros(3), 0.0
        self.saturated, self.amp_sat, self.slewed = (np.zeros(3, dtype=np.int64) for _ in range(3))

    def add(self, out: dict) -> None:
        self.e1 = np.maximum(self.e1, out["peak_abs_e1"])
        self.u = np.maximum(self.u, out["peak_abs_u"])
        self.f = max(self.f, out["peak_abs_f_ts"])
        self.saturated += out["saturated_steps"]
        self.amp_sat += out["amplifier_saturated_steps"]
        self.slewed += out["slew_limited_steps"]


def _progress(total: float, unit: str):
    from tqdm import tqdm  # noqa: PLC0415

    return tqdm(total=total, unit=unit, unit_scale=True, file=sys.stderr, leave=False)


def _run_fixed(req: RunRequest, loop: _Loop) -> _Driven:
    """The fixed-step loop, in chunks of whole recording periods: rows, status, peaks and
    counts over every step (the start point included, once)."""
    n_steps, record_every, p_ref = req.n_steps, req.record_every, loop.p_ref
    scan = loop.surface is not None
    chunk = max(1, CHUNK_STEPS // record_every) * record_every
    parts, done, x, status = [], 0, req.x0, SimStatus.OK
    fold = _Folded()
    bar = _progress(n_steps, "step") if req.progress and n_steps > chunk else None
    while True:
        n = min(chunk, n_steps - done)
        out = loop.simr.run(x, done, req.dt, n, record_every, req.integrator, p_ref, req.limits,
                            **({"surface": loop.surface} if scan else {}))
        keep = slice(0 if not parts else 1, None)  # the first row repeats the previous chunk's last
        # peaks over every step of the chunk (its start point included): max of the maxima,
        # sum of the counts, less the start point of a continued chunk (the previous chunk's
        # last point, counted there already; the same u, so the same test |u| >= u_max)
        fold.add(out)
        if parts and len(out["u"]):
            u0 = out["u"][0]
            if req.observer:
                fold.saturated -= (np.abs(u0) >= loop.u_max).astype(np.int64)
            u_amp = p_ref[abi.P.slice("u_amp")]
            fold.amp_sat -= (np.abs(u0) > u_amp).astype(np.int64)
            fold.slewed -= _slew_limited(req.model, u0, out["x"][0][facts.amplifier_states(req.desc.loop)], u_amp).astype(np.int64)
        parts.append({k: out[k][keep] for k in ("t", "x", "u", "f_ts")})
        done += out["steps"]
        status = out["status"]
        if bar is not None:
            bar.update(out["steps"])
        if status != SimStatus.OK or done >= n_steps:
            break
        x = out["x_final"]
    if bar is not None:
        bar.close()
    fault = None
    if status != SimStatus.OK:
        at_start = len(out["t"]) == 0  # the state handed to the loop was already bad
        step_fault = done if at_start else done + 1
        fault = {"t": step_fault * req.dt, "step": step_fault, "state": out["x_final"]}
    return _Driven(parts, status, done, done + 1, fold, fault, {})


@dataclass
class _Etd:
    """The exponential method's set-up of an adaptive run: the control block ctl
    (afmgen.abi.CTL), the largest step h_max [s], the ETD pairs of a span and of a shorter
    last span (None when not used)."""

    ctl: np.ndarray
    h_max: float
    etd: object = None
    etd_last: object = None


def _etd_setup(req: RunRequest, t_out: np.ndarray) -> _Etd:
    ctl = np.zeros(abi.CTL.size)
    setup = _Etd(ctl, dopri54_h_max(req))
    if req.integrator not in ("etd3", "auto"):
        return setup
    desc, span = req.desc, req.record_every * req.dt
    levels = ad.n_levels(span)
    up = 0 if req.scan else min(ad.ETD_UP, 60 - levels)  # steps of up to 2^up spans
    setup.etd = ad.etd_pair(desc, span * 2.0**up, levels + up)
    ctl[abi.CTL.offset("span")] = span
    ctl[abi.CTL.offset("etd_top")] = -up
    if len(t_out) > 1 and abs(t_out[-1] - t_out[-2] - span) > 1e-9 * span:  # a shorter last span
        last = float(t_out[-1] - t_out[-2])
        setup.etd_last = ad.etd_pair(desc, last * 2.0**up, levels + up)
        ctl[abi.CTL.offset("span_last")] = last
    if req.integrator == "etd3":  # auto: h_max stays dopri54's, for its turns
        setup.h_max = span * 2.0**up
    return setup


def dopri54_h_max(req: RunRequest) -> float:
    """DOPRI54's largest step [s]: H_MAX_SAFETY times its stability bound on the linearised
    loop (inf where there is none). A loop that is unstable at the equilibrium (run with
    --force) has no stable step at all: a step of any size on a growing mode grows with
    it, as the loop itself does. Its bound is then the one of its decaying modes
    (``afmgen.design.stability.largest_stable_step``), where a step too long is the
    method's fault, not the loop's."""
    h = req.h_stable
    if h > 0.0:
        return H_MAX_SAFETY * h if np.isfinite(h) else np.inf
    desc = req.desc
    key = [desc.loop_sha256, stability_fingerprint(), "largest_stable_step_decaying", "dopri5"]
    return H_MAX_SAFETY * float(cached(key, lambda: _decaying_step(desc.loop.J)))


def _decaying_step(J: np.ndarray) -> float:
    from afmgen.design.stability import largest_stable_step  # noqa: PLC0415  (mpmath)

    return largest_stable_step(J, J, "dopri5", decaying=True)


def _run_adaptive(req: RunRequest, loop: _Loop) -> _Driven:
    """The adaptive loop over the rows' times (afmgen.run.adaptive.output_times), in chunks
    of CHUNK_ROWS: the C loop keeps its state across calls (ctl), so the chunks do not
    change the result. Peaks over the output points and every accepted step's end;
    saturation counts over the output points (equally spaced: fractions of time)."""
    t_out = ad.output_times(req.n_steps, req.dt, req.record_every)
    t_stop = float(t_out[-1])
    atol_w = ad.atol_vector(req.desc, req.atol, observer=req.integrator != "etd3")
    settle = float(loop.p_ref[abi.P_SCAN.offset("settle")]) if req.scan else None
    breaks = ad.reference_breaks(loop.p_ref, 0.0, t_stop, settle)
    etd = _etd_setup(req, t_out)
    ctl = etd.ctl
    parts, status = [], SimStatus.OK
    fold = _Folded()
    steps = rejected = evals = 0
    x, g = np.asarray(req.x0, dtype=float), 0
    bar = _progress(t_stop, "s") if req.progress and len(t_out) > CHUNK_ROWS else None
    while g < len(t_out):
        chunk = t_out[g:g + CHUNK_ROWS + (g == 0)]  # CHUNK_ROWS intervals per call
        out = loop.simr.run_adaptive(x, chunk, t_stop, req.integrator, req.rtol, atol_w, ctl, h_max=etd.h_max,
                                     max_steps=req.max_steps - steps - rejected, breaks=breaks, etd=etd.etd,
                                     etd_last=etd.etd_last, resume=g > 0, p=loop.p_ref, limits=req.limits,
                                     **({"surface": loop.surface} if req.scan else {}))
        fold.add(out)
        parts.append({k: out[k] for k in ("t", "x", "u", "f_ts")})
        steps, rejected, evals = steps + out["steps"], rejected + out["rejected"], evals + out["evaluations"]
        status = out["status"]
        if bar is not None:
            bar.update(float(ctl[abi.CTL.offset("t")]) - bar.n)
        if status != SimStatus.OK:
            break
        g += len(chunk)
        x = out["x_final"]
    if bar is not None:
        bar.close()
    points = sum(len(p["t"]) for p in parts)
    fault = None
    if status != SimStatus.OK:
        fault = {"t": float(ctl[abi.CTL.offset("t")]), "step": steps, "state": out["x_final"]}
    meta = {"rtol": req.rtol, "atol": req.atol, "atol_per_state": atol_w.tolist(), "h_max": float(etd.h_max),
            "rejected_steps": rejected, "rhs_evaluations": evals, "max_steps": req.max_steps,
            "reference_breaks": len(breaks)}
    return _Driven(parts, status, steps, max(points, 1), fold, fault, meta)


def _slew_limited(model: ModelFile, u: np.ndarray, u_a: np.ndarray, u_amp: np.ndarray) -> np.ndarray:
    """(3,) bool: the amplifier's output u_a is at its slew limit under the command u, the
    same test the C loop counts (``<p>_sim.c``, saturated[SAT_SLEW])."""
    amp = model.amplifier
    if amp.slew_rate is None:
        return np.zeros(3, dtype=bool)
    u_in = np.where(u > u_amp, u_amp, np.where(u < -u_amp, -u_amp, u))
    omega = 2 * np.pi * np.asarray(amp.bandwidth)
    return np.abs(omega * (u_in - u_a)) > np.asarray(amp.slew_rate)


