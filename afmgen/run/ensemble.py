"""Run stage: ensembles. N trajectories of one scenario in one call of the generated C
(``<p>_simulate_many`` of ``<p>_ensemble.c``), stepping in lockstep with one dt and one
explicit integrator, each with its own initial state and run-time parameters.

Each trajectory reproduces ``afmgen.run.runtime.simulate`` with the same x0, p, dt and
integrator bit for bit (docs/ensembles.md); a trajectory that faults stops with its status
and step, the others go on. Long runs are cut into chunks for the progress bar; the
chunking does not change the result.
"""

from __future__ import annotations

import ctypes
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from afmgen import abi
from afmgen.codegen.lanes import BLOCK
from afmgen.codegen.render import c_name
from afmgen.design.description import describe
from afmgen.design.loop import N_U
from afmgen.errors import InputError
from afmgen.run.build import ensure_built
from afmgen.run.runtime import (CHUNK_STEPS, REFERENCES, check_raster_voltage, reference_parameters,
                                saturation_bound, stable_step)
from afmgen.spec.facts import INTEGRATOR_ID, INTEGRATORS, SimStatus
from afmgen.spec.types import ModelFile

EXPLICIT = tuple(m.name for m in INTEGRATORS if m.explicit)
_D = ctypes.POINTER(ctypes.c_double)
_L = ctypes.POINTER(ctypes.c_longlong)
_I = ctypes.POINTER(ctypes.c_int)


@dataclass
class Ensemble:
    """N trajectories of one scenario (SI). Per trajectory l: ``status[l]`` (SimStatus),
    ``steps[l]`` accepted steps, ``x_final[l]`` the final state (of a faulted trajectory:
    the offending state, or x0 when it failed the check at the start), ``fault_step[l]``
    (the step that faulted, 0 for the start, -1 when none), and the running peaks over
    every point like ``Result.meta`` of a single run. Recorded rows (``record_every``
    given): ``t`` (R,) s, ``x`` (N, R, n_w), ``u`` (N, R, 3) V, ``f_ts`` (N, R) N, at the
    start, every record_every steps and the last step; the rows of a trajectory after its
    last accepted step are NaN (a single run's extra row at the last good state, off the
    grid, is not kept)."""

    status: list[SimStatus]
    steps: np.ndarray  # (N,)
    fault_step: np.ndarray  # (N,)
    x_final: np.ndarray  # (N, n_w)
    x0: np.ndarray  # (N, n_w)
    params: np.ndarray  # (N, n_p)
    peak_abs_e1: np.ndarray  # (N, 3) m
    peak_abs_u: np.ndarray  # (N, 3) V
    peak_abs_f_ts: np.ndarray  # (N,) N
    saturated_steps: np.ndarray  # (N, 3) points with |u_i| at the law's bound p[3 + i]
    amplifier_saturated_steps: np.ndarray  # (N, 3) points with the command beyond the amplifier's range
    slew_limited_steps: np.ndarray  # (N, 3)
    t: np.ndarray | None = None
    x: np.ndarray | None = None
    u: np.ndarray | None = None
    f_ts: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def n(self) -> int:
        return len(self.status)


def _bind(lib, p: str):
    return abi.bind_all(lib, p, "ensemble")["simulate_many"]


def _ptr(a, kind=_D):
    return a.ctypes.data_as(kind) if a is not None else None


def _per_lane(value, name: str, width: int, what: str) -> np.ndarray | None:
    """``value`` as a float (N, width) array, or None."""
    if value is None:
        return None
    a = np.asarray(value, dtype=float)
    if a.ndim != 2 or a.shape[1] != width:
        raise InputError(f"{name}: must have shape (N, {width}) ({what}), got shape {a.shape}")
    return a


def simulate_many(
    model: ModelFile,
    scenario: str,
    x0s: np.ndarray | None = None,
    params: np.ndarray | str | None = None,
    t_end: float | None = None,
    dt: float | None = None,
    integrator: str | None = None,
    record_every: int | None = None,
    n: int | None = None,
    progress: bool = False,
    force: bool = False,
) -> Ensemble:
    """Simulate N trajectories of ``scenario`` (a plain loop) in one C call.

    ``x0s`` (N, n_w): initial states (None: the scenario's x0 for every trajectory);
    ``params`` (N, n_p): run-time parameters (``reference_parameters``: amplitude_x m,
    line_period s, line_step_y m, u_max (3) V, amplifier range (3) V), or a reference name
    ("zero", "raster"; None: "zero") with the saturation bound ``simulate`` uses, for every
    trajectory. N comes from x0s or params, else from ``n``. ``t_end``, ``dt``,
    ``integrator`` (explicit: euler, heun, rk4, dopri5) default to the scenario's options (for an
    adaptive default, its fixed-step method when explicit, else rk4);
    ``record_every`` None records no rows. A step beyond the integrator's stability bound is
    refused (InputError) unless ``force``. A fault of a trajectory does not raise: it is in
    ``status`` and ``fault_step``."""
    sc = model.scenario(scenario)
    opts = sc.options
    t_end = opts.t_end if t_end is None else t_end
    dt = opts.dt if dt is None else dt
    if integrator is None:  # the ensemble steps at a fixed dt: the scenario's fixed-step method, if explicit
        integrator = sc.fixed_integrator if sc.fixed_integrator in EXPLICIT else "rk4"
    for name, val in (("t_end", t_end), ("dt", dt)):
        if not (isinstance(val, (int, float)) and np.isfinite(val) and val > 0):
            raise InputError(f"{name}: must be a finite number > 0 s, got {val!r}")
    if dt > t_end:
        raise InputError(f"dt: must be <= t_end ({t_end} s), got {dt}")
    if integrator not in EXPLICIT:
        raise InputError(f"integrator: the ensemble runs the explicit methods {', '.join(EXPLICIT)}, got {integrator!r}")
    if record_every is not None and (not isinstance(record_every, (int, np.integer)) or not 1 <= record_every < 2**62):
        raise InputError(f"record_every: must be None or an integer in [1, 2**62), got {record_every!r}")
    if not t_end / dt < 2**62:
        raise InputError(f"t_end/dt: the number of steps must be below 2**62, got {t_end / dt:.3g}")
    desc = describe(model, scenario)
    n_w, n_p, n_u = desc.loop.n_w, abi.P.size, N_U
    x0s = _per_lane(x0s, "x0s", n_w, "x_t, v_t, x_p, v_p, observer states, amplifier")
    reference = "zero" if params is None else params
    if isinstance(reference, str):
        if reference not in REFERENCES:
            raise InputError(f"params: must be an (N, {n_p}) array or one of {', '.join(REFERENCES)}, got {reference!r}")
        params = None
    else:
        params = _per_lane(params, "params", n_p, "amplitude_x, line_period, line_step_y, u_max (3), amplifier range (3)")
        reference = None
    counts = {k: len(v) for k, v in (("x0s", x0s), ("params", params)) if v is not None}
    if n is not None:
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool):
            raise InputError(f"n: must be an integer >= 1, got {n!r}")
        counts["n"] = int(n)
    if not counts:
        raise InputError("n: give the number of trajectories (n, or x0s or params as an (N, ...) array)")
    if len(set(counts.values())) > 1:
        raise InputError(f"x0s, params, n: must agree on the number of trajectories, got "
                         f"{', '.join(f'{k} {v}' for k, v in counts.items())}")
    N = next(iter(counts.values()))
    if N < 1:
        raise InputError(f"n: the number of trajectories must be >= 1, got {N}")
    if reference == "raster":
        check_raster_voltage(model)
    if reference is not None:
        u_max = saturation_bound(model, reference) if sc.observer else np.full(3, np.inf)
        params = np.tile(reference_parameters(model, reference, u_max), (N, 1))
    if x0s is None:
        x0s = np.tile(desc.x0, (N, 1))

    wall0 = time.perf_counter()
    built = ensure_built(desc, force=force, target="ensemble")
    h_stable, _ = stable_step(desc, integrator)
    if dt > h_stable and not force:
        raise InputError(f"dt: {dt:g} s is beyond the stability bound of {integrator} on this closed loop "
                         f"(largest stable step {h_stable:.4g} s); use a smaller dt, another integrator, or force")
    run = _bind(ctypes.CDLL(str(built.lib)), c_name(scenario))
    n_steps = int(round(t_end / dt))
    limits = abi.LIMITS.vector(contact_gap=opts.contact_gap, state_bound=opts.state_bound)
    stages = max(len(m.tableau.c) for m in INTEGRATORS if m.explicit)
    work = np.empty(n_w * N + ((3 + stages) * n_w + n_p + n_u + 7) * BLOCK)
    x = np.ascontiguousarray(x0s.T)  # (n_w, N): the C layout, entry k of lane l at k * N + l
    p_soa = np.ascontiguousarray(params.T)
    status = np.zeros(N, dtype=np.intc)
    peaks = np.zeros((abi.PEAKS.size, N))
    saturated = np.zeros((abi.SATURATED.size, N), dtype=np.int64)
    steps = np.zeros(N, dtype=np.int64)
    fault_step = np.full(N, -1, dtype=np.int64)
    rec = record_every is not None
    every = int(record_every) if rec else max(1, n_steps)
    chunk = max(1, CHUNK_STEPS // every) * every
    parts, done, bar = [], 0, None
    if progress and n_steps > chunk:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=n_steps, unit="step", unit_scale=True, file=sys.stderr, leave=False)
    # a first call of 0 steps checks and folds the start points, and tells a fault at the
    # start (fault step 0) from one at the first step
    for k, m in enumerate([0, *[min(chunk, n_steps - s) for s in range(0, n_steps, chunk)]]):
        before = status.copy()
        rows = m // every + 2 if rec else 0
        rt, rx, ru, rf = (np.empty(rows), np.empty((rows, n_w, N)), np.empty((rows, n_u, N)),
                          np.empty((rows, N))) if rec else (None,) * 4
        xf, sd = np.empty((n_w, N)), np.zeros(N, dtype=np.int64)
        lanes = abi.fill(abi.LANES, False, n_lanes=N, x0=_ptr(x), p=_ptr(p_soa), limits=_ptr(limits), resume=int(k > 0))
        opt = abi.fill(abi.FIXED, False, step0=done, dt=float(dt), n_steps=m, integrator=INTEGRATOR_ID[integrator],
                       record_every=every)
        out_rows = abi.fill(abi.LANE_ROWS, False, rec_t=_ptr(rt), rec_x=_ptr(rx), rec_u=_ptr(ru), rec_f=_ptr(rf),
                            max_rows=rows, n_rows=0, x_final=_ptr(xf), steps_done=_ptr(sd, _L), status=_ptr(status, _I),
                            peaks=_ptr(peaks), saturated=_ptr(saturated, _L))
        code = run(ctypes.byref(lanes), ctypes.byref(opt), ctypes.byref(out_rows), _ptr(work))
        if code != SimStatus.OK:
            raise InputError(f"simulate_many: the C loop refused its arguments ({SimStatus(code).short})")
        new = (before == SimStatus.OK) & (status != SimStatus.OK)
        fault_step[new] = done + sd[new] + (1 if k > 0 else 0)
        steps[before == SimStatus.OK] += sd[before == SimStatus.OK]
        x = np.where((before == SimStatus.OK)[None, :], xf, x)
        if rec:
            r = out_rows.n_rows
            keep = slice(0 if k == 0 else 1, r)  # a continued call's first row repeats the last one
            parts.append((rt[keep], rx[keep], ru[keep], rf[keep]))
        done += m
        if bar is not None:
            bar.update(m)
        if not (status == SimStatus.OK).any():
            break
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - wall0
    out = Ensemble(
        status=[SimStatus(int(s)) for s in status], steps=steps, fault_step=fault_step, x_final=x.T.copy(),
        x0=np.array(x0s, dtype=float), params=np.array(params, dtype=float),
        peak_abs_e1=peaks[abi.PEAKS.slice("e1")].T.copy(), peak_abs_u=peaks[abi.PEAKS.slice("u")].T.copy(),
        peak_abs_f_ts=peaks[abi.PEAKS.offset("f_ts")].copy(), saturated_steps=saturated[abi.SATURATED.slice("law")].T.copy(),
        amplifier_saturated_steps=saturated[abi.SATURATED.slice("amp")].T.copy(),
        slew_limited_steps=saturated[abi.SATURATED.slice("slew")].T.copy(), wall_s=wall)
    if rec:
        t = np.concatenate([q[0] for q in parts])
        out.t = t
        out.x = np.concatenate([q[1] for q in parts]).transpose(2, 0, 1).copy()
        out.u = np.concatenate([q[2] for q in parts]).transpose(2, 0, 1).copy()
        out.f_ts = np.concatenate([q[3] for q in parts]).T.copy()
    out.meta = {
        "scenario": scenario, "controller": sc.controller, "model_file": model.name, "model_sha256": model.sha256,
        "code_sha256": built.code_sha256, "observer": sc.observer, "reference": reference, "n": N, "dt": dt,
        "t_end": n_steps * dt, "steps": n_steps, "integrator": integrator, "record_every": record_every,
        "largest_stable_step": h_stable, "units": {"dt": "s", "t_end": "s", "largest_stable_step": "s"},
        "steps_per_s": float(steps.sum() / wall) if wall > 0 else float("inf"),
    }
    return out
