"""Run stage: call the generated C loop once per chunk of steps and collect SI arrays.

The loop records every k-th step (decimation) in C, so a 1e8-step run needs only
1e8/k rows of memory. Long runs are cut into chunks of whole recording periods so that a
progress bar can advance; the chunking does not change the result (same steps, same
recorded rows).
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Union

import numpy as np

from afmgen import abi
from afmgen.cache import memo
from afmgen.errors import InputError, SimulationFault
from afmgen.files import check_out_file, write_atomic
from afmgen.physics.model import raster_reference, raster_voltage_need, scan_reference, shortest_line_period
from afmgen.physics.observers import STATE_NAMES
from afmgen.design.safety import stability_fingerprint
from afmgen.run.build import Built, cache_key, ensure_built
from afmgen.run.derived import cached
from afmgen.run.record import RunRecord, record
from afmgen.run import adaptive as ad
from afmgen.spec import facts
from afmgen.spec.facts import SimStatus
from afmgen.spec.schema import INTEGRATORS
from afmgen.spec.types import ModelFile

REFERENCES = ("zero", "raster")
CHUNK_STEPS = 10_000_000
CHUNK_ROWS = 2**17  # output intervals per call of the adaptive loop (progress; the result does not depend on it
# as long as it is a multiple of 2**adaptive.ETD_UP: the exponential method's long steps never cross a call)
MAX_STEPS = 10**9  # default budget of trial steps of an adaptive run
H_MAX_SAFETY = 0.9  # DOPRI54's largest step: this fraction of its stability bound on the linearised loop
TURNAROUND = 0.05  # fraction of the line period left out on each side of a raster event (summary)
# Units of the dimensional entries of Result.meta (also written into it as meta["units"]).
META_UNITS = {
    "dt": "s", "t_end": "s", "largest_stable_step": "s", "u_max": "V", "z_b": "m", "K_t": "N/m", "m_t": "kg",
    "A_H": "J", "R_H": "J m^6", "r_t": "m", "epsilon": "1", "reference_parameters.amplitude_x": "m",
    "reference_parameters.line_period": "s", "reference_parameters.line_step_y": "m",
}
STATUS_TEXT = {int(s): s.text for s in SimStatus if s is not SimStatus.OK}  # the C loop's faults, in words

if TYPE_CHECKING:
    from afmgen.design.description import Description

# What the run stage reads of a scenario: its Description, or the run-time record of it
# (afmgen.run.record), which a run on a warm cache reads from disk instead of designing.
Described = Union["Description", RunRecord]


@dataclass
class Result:
    """Recorded rows of one run (SI) and its metadata."""

    t: np.ndarray  # (N,) s
    x: np.ndarray  # (N, n_w): x_t, v_t, x_p, v_p, then the observer's states (component-major)
    u: np.ndarray  # (N, 3) V
    f_ts: np.ndarray  # (N,) N
    ref: np.ndarray  # (N, 6): x_1* (m), x_2* (m/s)
    meta: dict = field(default_factory=dict)
    wall_s: float = 0.0
    steps: int = 0
    extra: dict = field(default_factory=dict)  # more (N, ...) arrays of the .npz, e.g. a sampled run's y

    @property
    def x_t(self):
        return self.x[:, 0:3]

    @property
    def v_t(self):
        return self.x[:, 3:6]

    @property
    def x_p(self):
        return self.x[:, 6:9]

    @property
    def v_p(self):
        return self.x[:, 9:12]

    @property
    def e1(self):
        """Tip position error e_1 = x_t - x_1* (N, 3) [m]."""
        return self.x_t - self.ref[:, 0:3]

    @property
    def e_1(self):
        """Tip position error e_1 = x_t - x_1* (N, 3) [m] (the same as ``e1``)."""
        return self.e1

    @property
    def x_ref(self):
        """Reference position x_1* (N, 3) [m]."""
        return self.ref[:, 0:3]

    @property
    def v_ref(self):
        """Reference velocity x_2* (N, 3) [m/s]."""
        return self.ref[:, 3:6]

    @property
    def u_amp(self):
        """Voltage the amplifier applies to the piezotube (N, 3) [V]: its output state when
        it has a bandwidth, else the command ``u`` clipped to its range (meta ``amplifier``)."""
        amp = self.meta.get("amplifier") or {"u_max": [np.inf] * 3, "bandwidth": None}
        if amp["bandwidth"]:
            k = amp["state_index"]
            return self.x[:, k : k + 3]
        lim = np.asarray(amp["u_max"], dtype=float)
        u = self.extra.get("u_held", self.u)  # a sampled run holds a (delayed) command
        return np.where(u > lim, lim, np.where(u < -lim, -lim, u))

    def observer_state(self, name: str) -> np.ndarray:
        """(N, 3) observer component ``name`` (see afmgen.physics.observers.STATE_NAMES)."""
        names = STATE_NAMES[self.meta["observer"]]
        j = names.index(name)
        return self.x[:, 12 + 3 * j : 12 + 3 * j + 3]

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of the .npz (README, "Output format"), SI: t, the plant state, u,
        f_ts, the reference x_ref, v_ref, the tip error e_1, and the observer's estimates."""
        out = {"t": self.t, "x_t": self.x_t, "v_t": self.v_t, "x_p": self.x_p, "v_p": self.v_p, "u": self.u,
               "u_amp": self.u_amp, "f_ts": self.f_ts, "x_ref": self.x_ref, "v_ref": self.v_ref, "e_1": self.e_1}
        kind = self.meta.get("observer") if "sampled" not in self.meta else None  # the firmware keeps its estimate
        out.update(self.extra)
        if kind:
            for key, name in (("xhat_t", "xhat_1t"), ("vhat_t", "xhat_2t"), ("xhat_p", "xhat_1p"), ("vhat_p", "xhat_2p")):
                out[key] = self.observer_state(name)
            sigma = self.observer_state("sigma" if kind == "combined" else "sigma_2")
            out["f_hat"] = self.meta["m_t"] * sigma[:, 2]  # N: M_t sigma^ on the z axis
            if kind == "cascaded":
                out["sigma_1"] = self.observer_state("sigma_1")
        return out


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


def check_raster_voltage(model: ModelFile) -> None:
    """InputError when the raster of the model file needs more voltage on x than the
    amplifier delivers (:func:`afmgen.physics.model.raster_voltage_need`, a lower bound):
    no controller can follow that scan, so it is refused before any computation."""
    ras, u_amp = model.raster, model.amplifier.u_max[0]
    need = raster_voltage_need(model.plant, ras.amplitude_x, ras.line_period)
    if need > u_amp:
        shortest = shortest_line_period(model.plant, ras.amplitude_x, u_amp)
        raise InputError(
            f"reference.raster: line_period = {ras.line_period:g} s with amplitude_x = {ras.amplitude_x:g} m needs at "
            f"least {need:.4g} V on x ((k_p A + c_p 4 A/line_period)/T), beyond amplifier.u_max = {u_amp:g} V; "
            f"use line_period >= {shortest:.3g} s or a smaller amplitude_x")


def amplifier_flags(model: ModelFile, saturated: np.ndarray, slewed: np.ndarray, points: int) -> list[str]:
    """The summary's warnings for a run whose command exceeded the amplifier's range (or
    hit its slew limit) on more than ``[amplifier] max_saturated_fraction`` of its points:
    one line per kind, naming the axes and their fractions."""
    limit = model.amplifier.max_saturated_fraction
    flags = []
    for what, counts in (("beyond the amplifier's range", saturated), ("at the amplifier's slew-rate limit", slewed)):
        frac = np.asarray(counts) / max(points, 1)
        over = np.flatnonzero(frac > limit)
        if len(over):
            axes = ", ".join(f"{'xyz'[i]} {frac[i]:.3g}" for i in over)
            flags.append(f"the command was {what} on a fraction {axes} of the steps (amplifier.max_saturated_fraction "
                         f"= {limit:g}): the instrument cannot follow this run")
    return flags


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
        return simulate(model, src.name, reference=reference, quick_build=quick_build).meta["peak_abs_u"]

    return sec.saturation_margin * np.array(cached([cache_key(src), "peak_u_every_step", reference], peak), dtype=float)


def _abscissa(J: np.ndarray) -> float:
    from afmgen.design.stability import eigenvalues  # noqa: PLC0415  (mpmath, only on a cache miss)

    return max(float(ev.real.max()) for ev in eigenvalues(J))


def _largest_stable_step(J: np.ndarray, L: np.ndarray, integrator: str) -> float:
    from afmgen.design.stability import largest_stable_step  # noqa: PLC0415  (mpmath, only on a cache miss)

    return largest_stable_step(J, L, integrator)


def stable_step(desc: Described, integrator: str) -> tuple[float, float]:
    """(largest stable step [s] of ``integrator``, largest real part of the eigenvalues
    [1/s]) of the scenario's linearised loop (afmgen.design.stability), computed once per
    loop (keyed by ``loop_sha256``) and kept in the derived-results cache."""
    J, L = desc.loop.J, desc.loop.L
    code = stability_fingerprint()
    key = desc.loop_sha256
    method = facts.INTEGRATOR[integrator]
    if method.name == "etd3":  # J itself is integrated exactly: the linearised loop is stable at every step
        a = cached([key, code, "abscissa"], lambda: _abscissa(J))
        return float("inf"), float(a)
    integrator = method.fixed or integrator  # DOPRI54 steps with the dopri5 tableau
    h = cached([key, code, "largest_stable_step", integrator], lambda: _largest_stable_step(J, L, integrator))
    a = cached([key, code, "abscissa"], lambda: _abscissa(J))
    return float(h), float(a)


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

    An adaptive ``integrator`` (afmgen.spec.facts.ADAPTIVE: dopri54, etd3, auto) chooses its
    steps to meet ``rtol`` (1) and ``atol`` (m, for positions; the other states' follow
    from it, :func:`afmgen.run.adaptive.atol_vector`); ``dt`` and ``record_every`` then
    only place the rows (every record_every dt, the fixed-step rows' times), and
    ``max_steps`` bounds the trial steps. Defaults: the scenario's ``rtol``/``atol``.

    ``quick_build``: a loop not yet in the build cache is compiled unoptimised (about 0.4 s
    less to build, a few times slower to run, the same results bit for bit), for a design
    that runs once for milliseconds, e.g. each variant of a sweep (afmgen.run.build).
    """
    sc = model.scenario(scenario)
    sim = sc.options
    t_end = sim.t_end if t_end is None else t_end
    dt = sim.dt if dt is None else dt
    if integrator is None and rtol is not None and not facts.INTEGRATOR[sim.integrator].adaptive:
        integrator = "dopri54" if sim.integrator != "imex" else "etd3"  # --rtol alone: the adaptive method of its kind
    integrator = sim.integrator if integrator is None else integrator
    record_every = sim.record_every if record_every is None else record_every
    for name, val in (("--t-end", t_end), ("--dt", dt)):
        if not (isinstance(val, (int, float)) and np.isfinite(val) and val > 0):
            raise InputError(f"{name}: must be a finite number > 0 s, got {val!r}")
    if dt > t_end:
        raise InputError(f"--dt: must be <= --t-end ({t_end} s), got {dt}")
    if integrator not in INTEGRATORS:
        raise InputError(f"--integrator: must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    adaptive = facts.INTEGRATOR[integrator].adaptive
    if adaptive:
        rtol, atol, max_steps = _tolerances(sim, rtol, atol, max_steps)
    elif rtol is not None or atol is not None or max_steps is not None:
        what = "--rtol" if rtol is not None else "--atol" if atol is not None else "--max-steps"
        raise InputError(f"{what}: only with an adaptive integrator ({', '.join(facts.ADAPTIVE)}); {integrator} steps "
                         f"at the fixed --dt")
    if not isinstance(record_every, int) or not 1 <= record_every < 2**62:
        raise InputError(f"--record-every: must be an integer in [1, 2**62), got {record_every!r}")
    observer = sc.observer
    if observer and not facts.INTEGRATOR[integrator].observers:
        raise InputError(f"--integrator: {integrator} {facts.STATE_FEEDBACK_ONLY}; use etd3")
    if reference not in REFERENCES:
        raise InputError(f"--reference: must be one of {', '.join(REFERENCES)}, got {reference!r}")
    if reference == "raster" and scan is None:
        check_raster_voltage(model)
    # what the run reads of the description: from the disk cache when this model file and
    # afmgen's design code were described before (afmgen.run.record), else designed now
    desc = record(model, scenario, scan=scan[0] if scan else None)
    n_w = desc.loop.n_w
    x0 = desc.x0 if x0 is None else np.asarray(x0, dtype=float)
    if x0.shape != (n_w,):
        raise InputError(f"x0: must have {n_w} entries (x_t, v_t, x_p, v_p, observer states, amplifier), "
                         f"got shape {x0.shape}")
    if not t_end / dt < 2**62:
        raise InputError(f"--t-end/--dt: the number of steps must be below 2**62, got {t_end / dt:.3g}")
    n_steps = int(round(t_end / dt))
    limits = abi.LIMITS.vector(contact_gap=sim.contact_gap, state_bound=sim.state_bound)

    wall0 = time.perf_counter()
    # refuses an unstable loop unless force (afmgen.design.safety)
    built = ensure_built(desc, force=force, quick=quick_build)
    simr = _load_wrapper(built)
    h_stable, _ = stable_step(desc, integrator)
    if not adaptive and dt > h_stable and not force:
        raise InputError(
            f"--dt: {dt:g} s is beyond the stability bound of {integrator} on this closed loop "
            f"(largest stable step {h_stable:.4g} s); use a smaller --dt, another --integrator, or --force"
        )
    if scan is None:
        u_max = saturation_bound(model, reference, quick_build) if observer else np.full(3, np.inf)
        p_ref = reference_parameters(model, reference, u_max)
    else:
        p_ref = np.asarray(scan[3], dtype=float)
        u_max = p_ref[abi.P_SCAN.slice("u_max")]
    surface = (scan[1], scan[2]) if scan else None
    run = _run_adaptive if adaptive else _run_fixed
    r = run(simr, model, desc, integrator, x0, n_steps, dt, record_every, p_ref, u_max, limits, surface, progress,
            rtol=rtol, atol=atol, max_steps=max_steps, h_stable=h_stable, scan=scan)
    parts, status, done, points = r["parts"], r["status"], r["steps"], r["points"]
    f = r["fold"]
    peak_e1, peak_u, peak_f, saturated, amp_sat, slewed = f.e1, f.u, f.f, f.saturated, f.amp_sat, f.slewed
    wall = time.perf_counter() - wall0
    t = np.concatenate([p["t"] for p in parts])
    rec = {k: np.concatenate([p[k] for p in parts]) for k in ("x", "u", "f_ts")}
    if scan:  # the lateral reference of the frame; z* is the loop's own (the surface or the force loop)
        lat = scan_reference(t, *abi.reference(p_ref), p_ref[abi.P_SCAN.offset("settle")], np)
        ref = np.column_stack([lat[0], lat[1], 0 * t, lat[2], lat[3], 0 * t]) if len(t) else np.zeros((0, 6))
    else:
        ref = np.column_stack(raster_reference(t, *abi.reference(p_ref), np)) if len(t) else np.zeros((0, 6))
    meta = {
        "scenario": scenario,
        "controller": sc.controller,
        "model_file": model.name,
        "model_sha256": model.sha256,
        "code_sha256": built.code_sha256,
        "observer": observer,
        "reference": reference if scan is None else f"scan ({scan[0]} mode)",
        "u_max": u_max.tolist() if observer else None,
        "reference_parameters": dict(zip(("amplitude_x", "line_period", "line_step_y"), abi.reference(p_ref).tolist())),
        "largest_stable_step": h_stable,
        "z_b": desc.z_b,
        "K_t": [float(ax.k_t) for ax in desc.axes],
        "m_t": model.plant.m_t,
        "A_H": model.plant.A_H,
        "R_H": model.plant.R_H,
        "r_t": model.plant.r_t,
        "epsilon": model.plant.epsilon,
        "units": dict(META_UNITS),
        "dt": dt,
        "t_end": n_steps * dt,
        "integrator": integrator,
        "record_every": record_every,
        "steps": done,
        "truncated": status != SimStatus.OK,
        "status": STATUS_TEXT.get(status, "ok"),
        # running maxima over every step (the start and each accepted step), whatever
        # record_every: peak_abs_e1 (3,) m, peak_abs_u (3,) V, peak_abs_f_ts N;
        # saturated_steps (3,): points with |u| at u_max (output feedback only);
        # saturated_fraction (3,): of the points t_0 .. t_steps (steps + 1 of them)
        "peak_abs_e1": peak_e1.tolist(),
        "peak_abs_u": peak_u.tolist(),
        "peak_abs_f_ts": float(peak_f),
        "saturated_steps": saturated.tolist(),
        "saturated_fraction": (saturated / points).tolist(),
        # the amplifier ([amplifier]): its range u_amp (3,) V, bandwidth (3,) Hz or None,
        # slew_rate (3,) V/s or None; points whose command exceeded the range, or whose
        # output was slew-limited, per axis, and their fractions of the steps + 1 points
        "amplifier": {"u_max": [float(v) for v in model.amplifier.u_max],
                      "bandwidth": list(model.amplifier.bandwidth) if model.amplifier.bandwidth else None,
                      "slew_rate": list(model.amplifier.slew_rate) if model.amplifier.slew_rate else None,
                      "max_saturated_fraction": model.amplifier.max_saturated_fraction,
                      "state_index": amp_index(desc).start if desc.loop.n_a else None},
        "amplifier_saturated_steps": amp_sat.tolist(),
        "amplifier_saturated_fraction": (amp_sat / points).tolist(),
        "slew_limited_steps": slewed.tolist(),
        "slew_limited_fraction": (slewed / points).tolist(),
        "flags": amplifier_flags(model, amp_sat, slewed, points),
        **r["meta"],
    }
    result = Result(t=t, x=rec["x"], u=rec["u"], f_ts=rec["f_ts"], ref=ref, meta=meta, wall_s=wall, steps=done)
    if status != SimStatus.OK:
        bad, t_fault, step_fault = r["fault"]["state"], r["fault"]["t"], r["fault"]["step"]
        z_b = desc.z_b
        msg = (
            f"simulation: {STATUS_TEXT.get(status, 'fault')} at t = {t_fault:.6g} s (step {step_fault}); "
            f"x_t = [{', '.join(f'{v:.4g}' for v in bad[0:3])}] m, gap z_b + x_tz = {z_b + bad[2]:.4g} m, "
            f"x_p = [{', '.join(f'{v:.4g}' for v in bad[6:9])}] m"
        )
        meta["fault"] = {"t": t_fault, "step": step_fault, "state": bad.tolist()}
        raise SimulationFault(msg, result)
    return result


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


def _run_fixed(simr, model, desc, integrator, x0, n_steps, dt, record_every, p_ref, u_max, limits, surface, progress,
               **_) -> dict:
    """The fixed-step loop, in chunks of whole recording periods: rows, status, peaks and
    counts over every step (the start point included, once)."""
    observer = desc.scenario.observer
    scan = surface is not None
    chunk = max(1, CHUNK_STEPS // record_every) * record_every
    parts, done, x, status, bar = [], 0, x0, SimStatus.OK, None
    fold = _Folded()
    if progress and n_steps > chunk:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=n_steps, unit="step", unit_scale=True, file=sys.stderr, leave=False)
    while True:
        n = min(chunk, n_steps - done)
        out = simr.run(x, done, dt, n, record_every, integrator, p_ref, limits, **({"surface": surface} if scan else {}))
        keep = slice(0 if not parts else 1, None)  # the first row repeats the previous chunk's last
        # peaks over every step of the chunk (its start point included): max of the maxima,
        # sum of the counts, less the start point of a continued chunk (the previous chunk's
        # last point, counted there already; the same u, so the same test |u| >= u_max)
        fold.add(out)
        if parts and len(out["u"]):
            u0 = out["u"][0]
            if observer:
                fold.saturated -= (np.abs(u0) >= u_max).astype(np.int64)
            u_amp = p_ref[abi.P.slice("u_amp")]
            fold.amp_sat -= (np.abs(u0) > u_amp).astype(np.int64)
            fold.slewed -= _slew_limited(model, u0, out["x"][0][amp_index(desc)], u_amp).astype(np.int64)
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
        fault = {"t": step_fault * dt, "step": step_fault, "state": out["x_final"]}
    return dict(parts=parts, status=status, steps=done, points=done + 1, fold=fold, fault=fault, meta={})


def _tolerances(sim, rtol, atol, max_steps) -> tuple[float, float, int]:
    """rtol, atol [m] and max_steps of an adaptive run: the arguments, else the scenario's
    (or [simulation]'s) defaults, checked (InputError names the argument)."""
    rtol = sim.rtol if rtol is None else rtol
    if rtol is None:
        raise InputError("--rtol: an adaptive integrator needs a relative tolerance (simulation.rtol in the model file)")
    if not (isinstance(rtol, (int, float)) and np.isfinite(rtol) and ad.RTOL_MIN <= rtol < 1):
        raise InputError(f"--rtol: must be a number in [{ad.RTOL_MIN:g}, 1) (below it the error estimate is "
                         f"double-precision round-off), got {rtol!r}")
    atol = (sim.atol if sim.atol is not None else rtol * ad.LENGTH_SCALE) if atol is None else atol
    if not (isinstance(atol, (int, float)) and np.isfinite(atol) and atol >= 0):
        raise InputError(f"--atol: must be a finite number >= 0 m, got {atol!r}")
    max_steps = MAX_STEPS if max_steps is None else max_steps
    if not (isinstance(max_steps, int) and 1 <= max_steps < 2**62):
        raise InputError(f"--max-steps: must be an integer in [1, 2**62), got {max_steps!r}")
    return float(rtol), float(atol), max_steps


def _run_adaptive(simr, model, desc, integrator, x0, n_steps, dt, record_every, p_ref, u_max, limits, surface,
                  progress, rtol, atol, max_steps, h_stable, scan) -> dict:
    """The adaptive loop over the rows' times (afmgen.run.adaptive.output_times), in chunks
    of CHUNK_ROWS: the C loop keeps its state across calls (ctl), so the chunks do not
    change the result. Peaks over the output points and every accepted step's end;
    saturation counts over the output points (equally spaced: fractions of time)."""
    t_out = ad.output_times(n_steps, dt, record_every)
    t_stop = float(t_out[-1])
    atol_w = ad.atol_vector(desc, atol, observer=integrator != "etd3")
    settle = None
    if scan:
        settle = float(p_ref[abi.P_SCAN.offset("settle")])
    breaks = ad.reference_breaks(p_ref, 0.0, t_stop, settle)
    ctl = np.zeros(abi.CTL.size)
    etd = etd_last = None
    h_max = H_MAX_SAFETY * h_stable if np.isfinite(h_stable) else np.inf
    up = 0
    if integrator in ("etd3", "auto"):
        span = record_every * dt
        levels = ad.n_levels(span)
        up = 0 if scan else min(ad.ETD_UP, 60 - levels)  # steps of up to 2^up spans
        etd = ad.etd_pair(desc, span * 2.0**up, levels + up)
        ctl[abi.CTL.offset("span")] = span
        ctl[abi.CTL.offset("etd_top")] = -up
        if len(t_out) > 1 and abs(t_out[-1] - t_out[-2] - span) > 1e-9 * span:  # a shorter last span
            last = float(t_out[-1] - t_out[-2])
            etd_last = ad.etd_pair(desc, last * 2.0**up, levels + up)
            ctl[abi.CTL.offset("span_last")] = last
        if integrator == "etd3":  # auto: h_max stays dopri54's, for its turns
            h_max = span * 2.0**up
    parts, status, bar = [], SimStatus.OK, None
    fold = _Folded()
    steps = rejected = evals = 0
    x, g = np.asarray(x0, dtype=float), 0
    if progress and len(t_out) > CHUNK_ROWS:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=t_stop, unit="s", unit_scale=True, file=sys.stderr, leave=False)
    while g < len(t_out):
        chunk = t_out[g:g + CHUNK_ROWS + (g == 0)]  # CHUNK_ROWS intervals per call
        out = simr.run_adaptive(x, chunk, t_stop, integrator, rtol, atol_w, ctl, h_max=h_max,
                                max_steps=max_steps - steps - rejected, breaks=breaks, etd=etd, etd_last=etd_last,
                                resume=g > 0, p=p_ref, limits=limits, **({"surface": surface} if scan else {}))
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
    meta = {"rtol": rtol, "atol": atol, "atol_per_state": atol_w.tolist(), "h_max": float(h_max),
            "rejected_steps": rejected, "rhs_evaluations": evals, "max_steps": max_steps, "reference_breaks": len(breaks)}
    return dict(parts=parts, status=status, steps=steps, points=max(points, 1), fold=fold, fault=fault, meta=meta)


def amp_index(desc: Described) -> slice:
    """Where the amplifier's output u_a sits in the loop's state w (empty without a bandwidth)."""
    k = desc.loop.n_w - desc.loop.n_s - desc.loop.n_a
    return slice(k, k + desc.loop.n_a)


def _slew_limited(model: ModelFile, u: np.ndarray, u_a: np.ndarray, u_amp: np.ndarray) -> np.ndarray:
    """(3,) bool: the amplifier's output u_a is at its slew limit under the command u, the
    same test the C loop counts (``<p>_sim.c``, saturated[SAT_SLEW])."""
    amp = model.amplifier
    if amp.slew_rate is None:
        return np.zeros(3, dtype=bool)
    u_in = np.where(u > u_amp, u_amp, np.where(u < -u_amp, -u_amp, u))
    omega = 2 * np.pi * np.asarray(amp.bandwidth)
    return np.abs(omega * (u_in - u_a)) > np.asarray(amp.slew_rate)


def check_out_path(path: str | Path) -> Path:
    """Validate an output .npz path before any work is done (InputError otherwise)."""
    return check_out_file(path, (".npz",))


def write_npz(result: Result, path: str | Path) -> None:
    """Write the result as .npz (SI arrays + ``meta`` JSON string), atomically."""
    path = check_out_path(path)
    arrays, meta = result.arrays(), np.array(json.dumps(result.meta, sort_keys=True))
    try:
        write_atomic(path, lambda fh: np.savez(fh, **arrays, meta=meta))
    except OSError as exc:
        raise InputError(f"--out: cannot write in {str(path.parent)!r} ({exc.strerror})") from None


def line_tracking(result: Result, turnaround: float = TURNAROUND) -> list[dict]:
    """Tracking error of a raster run per line: for line n (t in [n T, (n+1) T), T the
    line period, where y* is constant) the RMS and the max of |e_1| on x and y [m] over
    its samples away from the turnarounds.

    A turnaround is the part of the line within ``turnaround`` * T (5 % by default, on
    either side) of an event of the reference: a y step (at n T, and the start of the
    run), or a reversal of the x triangle (at (n + 1/4) T, x* = A, and (n + 3/4) T,
    x* = -A). With the default 30 % of each line is left out: 5 % after its y step, 10 %
    around each reversal, 5 % before the next step. The thesis gives no scan, so this is
    afmgen's choice: it drops the transients the reference's corners and steps excite and
    keeps the part of the line an image would use. Every complete line is listed (the
    last one too when the run ends on a line boundary), or the recorded part of the first
    line when none is complete. Each entry: ``line`` (0-based), ``t0``, ``t1`` [s] (for
    an incomplete line ``t1`` is the last row's time), ``complete``, ``samples`` (kept),
    ``rms`` and ``max`` ([x, y], m; NaN when no sample is kept)."""
    T = result.meta["reference_parameters"]["line_period"]
    s = result.t / T
    line = np.floor(s)
    phase = s - line
    away = np.min(np.abs(phase[:, None] - np.array([0.0, 0.25, 0.75, 1.0])[None, :]), axis=1) >= turnaround
    n_complete = int(np.floor(s[-1] * (1 + 1e-12))) if len(s) else 0
    out = []
    for n in range(n_complete) if n_complete else range(1 if len(s) else 0):
        k = (line == n) & away
        e = np.abs(result.e_1[k, 0:2])
        rms = np.sqrt(np.mean(e**2, axis=0)) if k.any() else np.full(2, np.nan)
        mx = np.max(e, axis=0) if k.any() else np.full(2, np.nan)
        t1 = (n + 1) * T if n < n_complete else float(result.t[-1])
        out.append(dict(line=n, t0=n * T, t1=t1, complete=n < n_complete, samples=int(k.sum()),
                        rms=rms.tolist(), max=mx.tolist()))
    return out


def _after(delay: float, result: Result) -> str:
    return "at" if delay < 0.5 * result.meta["dt"] else f"{delay:.3g} s after"


def _final_at_event(result: Result, turnaround: float = TURNAROUND) -> dict[int, str]:
    """{axis: note} for the axes whose final |e_1| falls in a turnaround of the raster
    reference (the last row within ``turnaround`` line periods after a y step or an x
    reversal): that value is the reference's step, not a steady-state error."""
    meta = result.meta["reference_parameters"]
    T, step = meta["line_period"], meta["line_step_y"]
    t_last = result.t[-1]
    s = t_last / T
    line = np.floor(s)
    phase = s - line
    notes = {}
    if step != 0 and line >= 1 and phase < turnaround:
        t_ev = line * T
        before = result.t < t_ev
        prev = f"; |e1| y at the last row before it {abs(result.e_1[before, 1][-1]):.4e} m" if before.any() else ""
        notes[1] = (f"the final row (t = {t_last:g} s) is {_after(t_last - t_ev, result)} a y step of the raster "
                    f"reference (y* stepped by {step:g} m at t = {t_ev:g} s): final |e1| y is that step landing, not a "
                    f"steady-state error{prev}")
    if meta["amplitude_x"] != 0:
        for ev, where in ((0.25, "+A"), (0.75, "-A")):
            if 0 <= phase - ev < turnaround:
                t_ev = (line + ev) * T
                notes[0] = (f"the final row (t = {t_last:g} s) is {_after(t_last - t_ev, result)} a reversal of the x "
                            f"triangle (at x* = {where}, t = {t_ev:g} s): final |e1| x is in the turnaround")
    return notes


def summary(result: Result) -> str:
    """Short text summary: final and peak tip errors per axis, peak |u| (peaks over every
    step, meta ``peak_abs_e1``/``peak_abs_u``, not only the recorded rows), speed; for a
    raster run also the tracking error over the scan (:func:`line_tracking`: RMS and max
    of |e_1| on x and y per line, turnarounds excluded) for the last line and as a range
    over the lines, and a note when the final row sits at a step of the reference (a y
    step landing at t_end is the step's own error, not a steady-state one)."""
    e1 = result.e1
    meta = result.meta
    lines = [f"scenario {meta['scenario']} ({meta['controller']}), reference {meta['reference']}, "
             f"{meta['integrator']} dt = {meta['dt']:g} s, t_end = {meta['t_end']:g} s"]
    smp = meta.get("sampled")
    if smp:
        noise = ", ".join(f"{k} {v:g}" for k, v in smp["noise_std"].items()) or "none"
        adc = f"{smp['adc']['bits']} bits over +-{smp['adc']['range']:g} m" if smp["adc"] else "none"
        lines.append(f"sampled: firmware controller ({smp['precision']}, law {smp['law']}) at Ts = {smp['Ts']:g} s, "
                     f"zero-order hold, delay {smp['delay_samples']} samples, noise std [{noise}], ADC {adc}, "
                     f"seed {smp['seed']}")
    raster = meta.get("reference") == "raster" and "reference_parameters" in meta and len(result.t) > 0
    notes = _final_at_event(result) if raster else {}
    lines.append("axis   final |e1| [m]   peak |e1| [m]   peak |u| [V]")
    # peaks over every step (meta, from the C loop), else over the rows (a Result built elsewhere)
    pe1 = meta.get("peak_abs_e1") or np.max(np.abs(e1), axis=0)
    pu = meta.get("peak_abs_u") or np.max(np.abs(result.u), axis=0)
    for i, a in enumerate("xyz"):
        mark = "*" if i in notes else " "
        lines.append(f"  {a}    {abs(e1[-1, i]):12.4e}{mark}   {pe1[i]:12.4e}   {pu[i]:12.4e}")
    for i in sorted(notes):
        lines.append(f"* {'xyz'[i]}: {notes[i]}")
    if raster:
        lines += _tracking_lines(line_tracking(result), meta["reference_parameters"]["line_period"])
    rate = result.steps / result.wall_s if result.wall_s > 0 else float("inf")
    if smp:
        counts = ", ".join(f"{k} {v}" for k, v in smp["ctrl_status_counts"].items() if v)
        lines.append(f"controller saturation |u| <= [{', '.join(f'{v:.4g}' for v in meta['u_max'])}] V; "
                     f"step status counts: {counts}")
    elif meta.get("observer"):
        u_max = ", ".join(f"{v:.4g}" for v in meta["u_max"])
        line = f"observer {meta['observer']}, saturation |u| <= [{u_max}] V"
        if "saturated_steps" in meta:
            frac = ", ".join(f"{v:.3g}" for v in meta["saturated_fraction"])
            line += f", saturated steps [{', '.join(str(n) for n in meta['saturated_steps'])}] (fraction [{frac}])"
        lines.append(line)
    if "amplifier" in meta:
        amp = meta["amplifier"]
        text = ", ".join("inf" if not np.isfinite(v) else f"{v:.4g}" for v in amp["u_max"])
        line = f"amplifier |u| <= [{text}] V"
        if amp.get("bandwidth"):
            line += f", bandwidth [{', '.join(f'{v:.4g}' for v in amp['bandwidth'])}] Hz"
        if amp.get("slew_rate"):
            line += f", slew rate [{', '.join(f'{v:.4g}' for v in amp['slew_rate'])}] V/s"
        frac = ", ".join(f"{v:.3g}" for v in meta["amplifier_saturated_fraction"])
        line += f"; command beyond range on [{', '.join(str(n) for n in meta['amplifier_saturated_steps'])}] steps " \
                f"(fraction [{frac}])"
        if amp.get("slew_rate"):
            line += f", slew-limited on [{', '.join(str(n) for n in meta['slew_limited_steps'])}]"
        lines.append(line)
    for flag in meta.get("flags", []):
        lines.append(f"FLAGGED {flag}")
    if not smp:
        lines.append(f"largest stable step of {meta['integrator']}: {meta['largest_stable_step']:.4g} s")
    what = "samples" if smp else "steps"
    lines.append(f"{what} {result.steps}, rows {len(result.t)}, wall {result.wall_s:.3f} s, {rate:.3e} {what}/s")
    return "\n".join(lines)


def _span(values: list[float]) -> str:
    v = [x for x in values if np.isfinite(x)]
    return f"{min(v):.4e} .. {max(v):.4e}" if v else "n/a"


def _tracking_lines(per_line: list[dict], T: float) -> list[str]:
    out = [f"raster tracking |e1| per line of {T:g} s, turnarounds excluded (samples within {TURNAROUND:.0%} of the "
           f"line period of a y step or an x reversal):"]
    if not per_line:
        return out
    last, n = per_line[-1], len(per_line)
    head = "axis   RMS last line [m]   max last line [m]"
    out.append(head + (f"   RMS lines 1-{n} [m]          max lines 1-{n} [m]" if n > 1 else ""))
    for i, a in enumerate("xy"):
        row = f"  {a}       {last['rms'][i]:11.4e}         {last['max'][i]:11.4e}"
        if n > 1:
            row += f"     {_span([r['rms'][i] for r in per_line])}   {_span([r['max'][i] for r in per_line])}"
        out.append(row)
    what = f"line {last['line'] + 1} of {n}" if last["complete"] else "line 1, incomplete"
    out.append(f"(last line: {what}, t = {last['t0']:g} .. {last['t1']:g} s)")
    return out
