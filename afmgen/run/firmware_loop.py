"""Sampled-data simulation: the firmware controller library in the loop.

``simulate_sampled`` runs the scenario's firmware controller (``<s>_ctrl.c``, or
``<s>_ctrl_f32.c`` with ``float32``), the C that ``generate`` delivers, at its sample
period Ts with a zero-order hold, inside the continuous plant (2.2) behind the amplifier.
The measurement can carry seeded white noise and pass an ADC; the command can reach the
plant some samples late. The driver is ``templates/sampled.c.j2``; see docs/sampled.md.
"""

from __future__ import annotations

import ctypes
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from afmgen import abi
from afmgen.cache import memo
from afmgen.codegen.sampled_driver import MAX_DELAY
from afmgen.design.description import describe
from afmgen.errors import InputError, SimulationFault
from afmgen.physics.model import raster_reference
from afmgen.run.build import checked, ensure_built
from afmgen.run.request import RunRequest, resolve
from afmgen.run.result import META_UNITS, REFERENCE_KEYS, STATUS_TEXT, Result, amplifier_meta, fault_text, model_meta
from afmgen.run.runtime import reference_parameters, saturation_bound
from afmgen.modelfile import facts
from afmgen.modelfile.facts import CtrlStatus, SimStatus
from afmgen.modelfile.types import ModelFile

CHUNK_SAMPLES = 1_000_000
# The channel groups an ADC quantises (the velocities of state feedback are taken as measured).
POSITIONS = ("x_t", "x_p")


@dataclass(frozen=True)
class Adc:
    """An ADC on the position channels: ``bits`` and the full-scale range +-``range_m`` [m]."""

    bits: int
    range_m: float

    @property
    def lsb_m(self) -> float:
        """One least significant bit [m]."""
        return 2.0 * self.range_m / 2.0**self.bits


def channels(model: ModelFile, scenario: str) -> list[str]:
    """Names of the measured channels y of a scenario's firmware, e.g. ['x_t_x', ..., 'x_p_z']."""
    desc = describe(model, scenario)
    names = [f"{n}_{a}" for n, _ in facts.PLANT_STATES for a in "xyz"]
    return [names[i] for i in desc.json()["firmware"]["y_index"]]


def _groups(chan: list[str]) -> list[str]:
    return list(dict.fromkeys(c[:-2] for c in chan))


def _noise_vector(noise: dict[str, float] | None, chan: list[str]) -> np.ndarray:
    groups = _groups(chan)
    out = np.zeros(len(chan))
    for name, sigma in (noise or {}).items():
        if name not in groups:
            raise InputError(f"--noise: {name!r} is not measured by this scenario (measured: {', '.join(groups)})")
        if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or not (math.isfinite(sigma) and sigma >= 0):
            raise InputError(f"--noise: {name} must be a finite standard deviation >= 0 (SI), got {sigma!r}")
        out[[i for i, c in enumerate(chan) if c[:-2] == name]] = float(sigma)
    return out


def _check_adc(adc: Adc | None) -> None:
    if adc is None:
        return
    if isinstance(adc.bits, bool) or not isinstance(adc.bits, int) or not 1 <= adc.bits <= 30:
        raise InputError(f"--adc: bits must be an integer in [1, 30], got {adc.bits!r}")
    if not (isinstance(adc.range_m, (int, float)) and math.isfinite(adc.range_m) and adc.range_m > 0):
        raise InputError(f"--adc: range must be a finite number > 0 m, got {adc.range_m!r}")


class _Lib:
    """ctypes view of one precision's driver in a sampled build (argument types from afmgen.abi)."""

    def __init__(self, path, q: str):
        lib = ctypes.CDLL(str(path))
        fns = abi.bind_all(lib, q, "sampled")
        self.size, self.init, self.run, self.state = (fns[k] for k in ("sampled_size", "sampled_init", "sampled_run",
                                                                         "sampled_state"))
        self.lib = lib


_LIBS = memo("afmgen.run.firmware_loop.libraries")  # (library, controller prefix) -> _Lib


DIVERGING_GROWTH = 10.0  # peak |e_1| over the start's |e_1|, with the controller mostly saturated


def _regulation_flags(model: ModelFile, verdict, saturated: int, samples: int, peak_e1: np.ndarray,
                      e1_start: np.ndarray) -> list[str]:
    """Warnings of a sampled run: a design forced past the safety check, and a loop that
    does not regulate: the controller at its bound on more than ``[amplifier]
    max_saturated_fraction`` of the samples while |e_1| grew DIVERGING_GROWTH-fold."""
    flags = [f"forced: {verdict.message}"] if not verdict.safe else []
    frac, limit = saturated / max(samples, 1), model.amplifier.max_saturated_fraction
    start, peak = float(np.max(e1_start)), float(np.max(peak_e1))
    if frac > limit and peak > DIVERGING_GROWTH * start:
        flags.append(f"diverging: the controller sat at its bound on {frac:.3g} of the samples while |e_1| grew "
                     f"from {start:.3g} m to {peak:.3g} m: the sampled loop does not regulate")
    return flags


def _ptr(a):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) if a is not None else None


def simulate_sampled(
    model: ModelFile,
    scenario: str,
    reference: str = "zero",
    t_end: float | None = None,
    dt: float | None = None,
    float32: bool = False,
    delay: int = 0,
    noise: dict[str, float] | None = None,
    adc: Adc | None = None,
    seed: int = 0,
    record_every: int | None = None,
    progress: bool = False,
    force: bool = False,
) -> Result:
    """Run the firmware controller of ``scenario`` at its Ts in the loop with the plant.

    ``dt`` [s] bounds the plant's RK4 step (default: the scenario's dt); the plant takes
    h = Ts / ceil(Ts / dt) steps. ``delay`` [samples] holds each command that many periods before the plant sees it;
    ``noise`` maps a measured channel group (x_t, v_t, x_p, v_p, as the scenario
    measures them) to a standard deviation [SI]; ``adc`` quantises the position
    channels; ``seed`` makes the noise reproducible bit for bit. ``record_every`` counts
    samples (default: the [simulation] row spacing in time, at least one sample). The
    controller's saturation bound is the continuous simulation's for output feedback
    (5.10), the model file's ``[firmware] u_max`` for state feedback. A design whose
    sampled loop is unstable at Ts is refused (InputError naming the largest stable Ts)
    unless ``force``; a run that then diverges raises SimulationFault.
    """
    fw = _firmware_options(float32, delay, noise, adc, seed)
    req = resolve(model, scenario, "sampled", reference=reference, t_end=t_end, dt=dt, record_every=record_every,
                  progress=progress, force=force)
    return _run(req, fw)


@dataclass(frozen=True)
class _Options:
    """The sampled run's own arguments, checked: the firmware's precision, the command's
    delay [samples], the noise std per channel group [SI], the ADC and the noise seed."""

    float32: bool
    delay: int
    noise: dict
    adc: Adc | None
    seed: int


def _firmware_options(float32: bool, delay, noise, adc, seed) -> _Options:
    if isinstance(delay, bool) or not isinstance(delay, int) or not 0 <= delay <= MAX_DELAY:
        raise InputError(f"--delay: must be an integer number of samples in [0, {MAX_DELAY}], got {delay!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**64:
        raise InputError(f"--seed: must be an integer in [0, 2**64), got {seed!r}")
    _check_adc(adc)
    return _Options(bool(float32), delay, dict(noise or {}), adc, seed)


@dataclass(frozen=True, eq=False)
class _Loop:
    """The run objects of a sampled run: the measured channels, the plant's substeps per
    sample, the controller's bound u_max (3,) V and the run-time parameters p."""

    channels: list[str]
    substeps: int
    u_max: np.ndarray
    p: np.ndarray


@dataclass
class _Rows:
    """The rows of a sampled run as the driver wrote them, the final status and the samples done."""

    rows: dict
    status: int
    done: int


def _run(req: RunRequest, fw: _Options) -> Result:
    """Build the sampled loop of a resolved request, run it and collect the Result."""
    model, sc, desc = req.model, req.model.scenario(req.scenario), req.desc
    chan = channels(model, req.scenario)
    sigma = _noise_vector(fw.noise, chan)
    substeps = max(1, math.ceil(req.Ts / req.dt * (1 - 1e-12)))  # plant steps h = Ts / substeps <= dt
    n_xa = facts.N_X + desc.loop.n_a

    wall0 = time.perf_counter()
    built = ensure_built(desc, force=req.force, target="sampled")  # refuses an unstable sampled loop unless force
    verdict = checked(desc)  # safe, or forced: then its reason is a flag of the run
    lib = _library(built.lib, sc.c_name + ("_f32" if fw.float32 else ""))
    u_max = saturation_bound(model, req.reference) if sc.observer else np.array(model.firmware.u_max, dtype=float)
    p = reference_parameters(model, req.reference)
    buffer = ctypes.create_string_buffer(lib.size() + 16)
    handle = ctypes.addressof(buffer) + (-ctypes.addressof(buffer)) % 16  # aligned for doubles
    xa0 = np.concatenate([desc.x0[: facts.N_X], np.zeros(desc.loop.n_a)])
    adc_range = (np.array([fw.adc.range_m if c[:-2] in POSITIONS else 0.0 for c in chan]) if fw.adc
                 else np.zeros(len(chan)))
    setup = abi.fill(abi.SAMPLED_SETUP, False, xa0=_ptr(xa0), p=_ptr(p), limits=_ptr(req.limits), u_max=_ptr(u_max),
                     noise_std=_ptr(sigma), seed=fw.seed, adc_bits=fw.adc.bits if fw.adc else 0,
                     adc_range=_ptr(adc_range), delay=fw.delay, substeps=substeps)
    status = lib.init(handle, ctypes.byref(setup))
    if status == SimStatus.BAD_ARGUMENT:
        raise InputError("--sampled: the driver refused its arguments (noise, ADC, delay or u_max out of range)")
    run0 = time.perf_counter()  # built, loaded and set up: the samples start
    got = _drive(lib, handle, req, status, n_xa, len(chan))
    now = _point(lib, handle, n_xa, len(chan))
    if got.status == SimStatus.OK:  # the sample the run stands at (t_end), the last row
        for name, a in (("t", [now["t"]]), ("x", [now["x"]]), ("u", [now["u"]]), ("y", [now["y"]]),
                        ("f", [now["f"]]), ("s", [now["status"]])):
            got.rows[name].append(np.asarray(a))
    wall = time.perf_counter() - wall0
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in got.rows.items()}
    t = cat["t"]
    ref = np.column_stack(raster_reference(t, *abi.reference(p), np)) if len(t) else np.zeros((0, 6))
    meta = _meta(req, fw, built.code_sha256, _Loop(chan, substeps, u_max, p), got, now)
    meta["flags"] += _regulation_flags(model, verdict, now["counts"][CtrlStatus.SATURATED], got.done + 1,
                                       now["peaks"][abi.PEAKS.slice("e1")],
                                       np.abs(cat["x"][0, 0:3] - ref[0, 0:3]) if len(t) else np.zeros(3))
    extra = {"u_held": cat["u"][:, 3:6] if len(t) else np.zeros((0, 3)), "y": cat["y"],
             "ctrl_status": cat["s"].astype(np.int32)}
    result = Result(t=t, x=cat["x"], u=cat["u"][:, 0:3] if len(t) else np.zeros((0, 3)), f_ts=cat["f"], ref=ref,
                    meta=meta, wall_s=wall, build_s=run0 - wall0, steps=got.done, extra=extra)
    if got.status != SimStatus.OK:
        meta["fault"] = {"t": now["t"], "sample": now["k"], "state": now["x"].tolist()}
        raise SimulationFault(fault_text("sampled simulation", got.status, now["t"], f"sample {now['k']}", now["x"],
                                         desc.z_b), result)
    return result


def _library(lib_path, q: str) -> _Lib:
    key = (str(lib_path), q)
    if key not in _LIBS:
        _LIBS[key] = _Lib(lib_path, q)
    return _LIBS[key]


def _drive(lib: _Lib, handle: int, req: RunRequest, status: int, n_xa: int, n_y: int) -> _Rows:
    """The driver's calls, CHUNK_SAMPLES samples each, until t_end or a fault."""
    n_samples, record_every = req.n_steps, req.record_every
    rows = {"t": [], "x": [], "u": [], "y": [], "f": [], "s": []}
    done, bar = 0, None
    if req.progress and n_samples > CHUNK_SAMPLES:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=n_samples, unit="sample", unit_scale=True, file=sys.stderr, leave=False)
    while status == SimStatus.OK and done < n_samples:
        n = min(CHUNK_SAMPLES, n_samples - done)
        cap = n // record_every + 2
        t, x, u = np.empty(cap), np.empty((cap, n_xa)), np.empty((cap, 6))
        y, f, s = np.empty((cap, n_y)), np.empty(cap), np.empty(cap, dtype=np.intc)
        out = abi.fill(abi.SAMPLED_ROWS, False, rec_t=_ptr(t), rec_x=_ptr(x), rec_u=_ptr(u), rec_y=_ptr(y), rec_f=_ptr(f),
                       rec_status=s.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), max_rows=cap, n_rows=0, samples_done=0)
        status = lib.run(handle, n, record_every, ctypes.byref(out))
        m = out.n_rows
        for name, a in (("t", t), ("x", x), ("u", u), ("y", y), ("f", f), ("s", s)):
            rows[name].append(a[:m])
        done += out.samples_done
        if bar is not None:
            bar.update(out.samples_done)
    if bar is not None:
        bar.close()
    return _Rows(rows, status, done)


def _point(lib: _Lib, handle: int, n_xa: int, n_y: int) -> dict:
    """The sample the run stands at (the driver writes a row before a period): its index
    k, time t [s], state x, command u, measurement y, force f [N], the controller's
    status, and the run's peaks and counts."""
    x_now, u_now, y_now = np.empty(n_xa), np.empty(6), np.empty(n_y)
    counts_layout = abi.sampled_counts(len(CtrlStatus))
    peaks, counts = np.empty(abi.PEAKS.size), np.zeros(counts_layout.size, dtype=np.int64)
    now = abi.fill(abi.SAMPLED_POINT, False, k=0, t=0.0, xa=_ptr(x_now), u=_ptr(u_now), y=_ptr(y_now), f=0.0, status=0,
                   peaks=_ptr(peaks), counts=counts.ctypes.data_as(ctypes.POINTER(ctypes.c_longlong)))
    lib.state(handle, ctypes.byref(now))
    return {"k": now.k, "t": now.t, "x": x_now, "u": u_now, "y": y_now, "f": now.f, "status": now.status,
            "peaks": peaks, "counts": counts, "counts_layout": counts_layout}


def _meta(req: RunRequest, fw: _Options, code_sha256: str, loop: _Loop, got: _Rows, now: dict) -> dict:
    model, sc, desc, Ts, done = req.model, req.model.scenario(req.scenario), req.desc, req.Ts, got.done
    chan, substeps, u_max, p = loop.channels, loop.substeps, loop.u_max, loop.p
    peaks, counts, layout = now["peaks"], now["counts"], now["counts_layout"]
    ctrl = layout.offset("ctrl")  # the controller's status codes, counted from here
    adc = fw.adc
    substep_points = max(done * substeps, 1)
    return {
        **model_meta(model, req.scenario, code_sha256, desc),
        "reference": req.reference,
        "reference_parameters": dict(zip(REFERENCE_KEYS, abi.reference(p).tolist())),
        "sampled": {"Ts": Ts, "precision": "float" if fw.float32 else "double", "law": model.firmware.law,
                    "delay_samples": fw.delay, "noise_std": dict(fw.noise), "seed": fw.seed,
                    "adc": {"bits": adc.bits, "range": adc.range_m, "lsb": adc.lsb_m} if adc else None,
                    "channels": chan, "plant_substeps": substeps, "plant_step": Ts / substeps,
                    "ctrl_status_counts": {s.name: int(counts[ctrl + int(s)]) for s in CtrlStatus}},
        "u_max": u_max.tolist(),
        "units": {**META_UNITS, "sampled.Ts": "s", "sampled.plant_step": "s", "sampled.adc.range": "m",
                  "sampled.adc.lsb": "m", "sampled.noise_std": "SI of the channel (m, m/s)"},
        "dt": Ts / substeps, "t_end": req.n_steps * Ts, "integrator": "rk4", "record_every": req.record_every,
        "largest_stable_step": float("nan"), "steps": done, "truncated": got.status != SimStatus.OK,
        "status": STATUS_TEXT.get(got.status, "ok"),
        # peaks over every plant substep (e_1, f_ts) and every command (u)
        "peak_abs_e1": peaks[abi.PEAKS.slice("e1")].tolist(), "peak_abs_u": peaks[abi.PEAKS.slice("u")].tolist(),
        "peak_abs_f_ts": float(peaks[abi.PEAKS.offset("f_ts")]),
        "saturated_steps": [int(counts[ctrl + CtrlStatus.SATURATED])] * 3 if sc.observer else [0, 0, 0],
        "saturated_fraction": [counts[ctrl + CtrlStatus.SATURATED] / max(done + 1, 1)] * 3 if sc.observer else [0.0] * 3,
        # the amplifier's output follows the plant's state in the recorded x
        **amplifier_meta(model, facts.N_X if desc.loop.n_a else None, counts[layout.slice("amp")],
                         counts[layout.slice("slew")], substep_points),
    }
