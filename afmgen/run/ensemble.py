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
from afmgen.design.loop import N_U
from afmgen.errors import InputError
from afmgen.run.build import ensure_built
from afmgen.run.request import EXPLICIT, REFERENCES, RunRequest, resolve  # noqa: F401  (EXPLICIT: re-exported)
from afmgen.run.runtime import CHUNK_STEPS, reference_parameters, saturation_bound
from afmgen.modelfile.facts import INTEGRATOR_ID, INTEGRATORS, SimStatus
from afmgen.modelfile.types import ModelFile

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
    reference, params = _reference_or_params(params)
    req = resolve(model, scenario, "ensemble", reference=reference, t_end=t_end, dt=dt, integrator=integrator,
                  record_every=record_every, progress=progress, force=force)
    x0s, params = _lanes(req, x0s, params, n)
    return _run(req, x0s, params)


def _reference_or_params(params) -> tuple[str | None, np.ndarray | None]:
    """(the reference name, None) or (None, the (N, n_p) parameters) of ``params``."""
    n_p = abi.P.size
    reference = "zero" if params is None else params
    if isinstance(reference, str):
        if reference not in REFERENCES:
            raise InputError(f"params: must be an (N, {n_p}) array or one of {', '.join(REFERENCES)}, got {reference!r}")
        return reference, None
    return None, _per_lane(params, "params", n_p, "amplitude_x, line_period, line_step_y, u_max (3), amplifier range (3)")


def _lanes(req: RunRequest, x0s, params, n) -> tuple[np.ndarray, np.ndarray]:
    """The (N, n_w) initial states and (N, n_p) parameters of the trajectories, N from
    whichever of x0s, params and n is given (they must agree)."""
    desc = req.desc
    x0s = _per_lane(x0s, "x0s", desc.loop.n_w, "x_t, v_t, x_p, v_p, observer states, amplifier")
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
    if req.reference is not None:
        u_max = saturation_bound(req.model, req.reference) if req.observer else np.full(3, np.inf)
        params = np.tile(reference_parameters(req.model, req.reference, u_max), (N, 1))
    if x0s is None:
        x0s = np.tile(desc.x0, (N, 1))
    return x0s, params


@dataclass
class _State:
    """The lanes' state across the C calls, in the C layout (entry k of lane l at k * N + l):
    x (n_w, N), p (n_p, N), status, peaks, counts, accepted steps and fault steps."""

    x: np.ndarray
    p: np.ndarray
    status: np.ndarray
    peaks: np.ndarray
    saturated: np.ndarray
    steps: np.ndarray
    fault_step: np.ndarray

    @classmethod
    def start(cls, x0s: np.ndarray, params: np.ndarray) -> _State:
        N = len(x0s)
        return cls(np.ascontiguousarray(x0s.T), np.ascontiguousarray(params.T), np.zeros(N, dtype=np.intc),
                   np.zeros((abi.PEAKS.size, N)), np.zeros((abi.SATURATED.size, N), dtype=np.int64),
                   np.zeros(N, dtype=np.int64), np.full(N, -1, dtype=np.int64))


def _run(req: RunRequest, x0s: np.ndarray, params: np.ndarray) -> Ensemble:
    wall0 = time.perf_counter()
    built = ensure_built(req.desc, force=req.force, target="ensemble")
    run = _bind(ctypes.CDLL(str(built.lib)), c_name(req.scenario))
    st = _State.start(x0s, params)
    parts = _drive(req, run, st)
    wall = time.perf_counter() - wall0
    peaks, saturated = st.peaks, st.saturated
    out = Ensemble(
        status=[SimStatus(int(s)) for s in st.status], steps=st.steps, fault_step=st.fault_step, x_final=st.x.T.copy(),
        x0=np.array(x0s, dtype=float), params=np.array(params, dtype=float),
        peak_abs_e1=peaks[abi.PEAKS.slice("e1")].T.copy(), peak_abs_u=peaks[abi.PEAKS.slice("u")].T.copy(),
        peak_abs_f_ts=peaks[abi.PEAKS.offset("f_ts")].copy(), saturated_steps=saturated[abi.SATURATED.slice("law")].T.copy(),
        amplifier_saturated_steps=saturated[abi.SATURATED.slice("amp")].T.copy(),
        slew_limited_steps=saturated[abi.SATURATED.slice("slew")].T.copy(), wall_s=wall)
    if req.record_every is not None:
        out.t = np.concatenate([q[0] for q in parts])
        out.x = np.concatenate([q[1] for q in parts]).transpose(2, 0, 1).copy()
        out.u = np.concatenate([q[2] for q in parts]).transpose(2, 0, 1).copy()
        out.f_ts = np.concatenate([q[3] for q in parts]).T.copy()
    sc = req.model.scenario(req.scenario)
    out.meta = {
        "scenario": req.scenario, "controller": sc.controller, "model_file": req.model.name,
        "model_sha256": req.model.sha256, "code_sha256": built.code_sha256, "observer": sc.observer,
        "reference": req.reference, "n": len(x0s), "dt": req.dt, "t_end": req.n_steps * req.dt, "steps": req.n_steps,
        "integrator": req.integrator, "record_every": req.record_every, "largest_stable_step": req.h_stable,
        "units": {"dt": "s", "t_end": "s", "largest_stable_step": "s"},
        "steps_per_s": float(st.steps.sum() / wall) if wall > 0 else float("inf"),
    }
    return out


def _drive(req: RunRequest, run, st: _State) -> list[tuple]:
    """The C calls, CHUNK_STEPS steps each (whole recording periods), updating ``st``;
    the recorded parts (t, x, u, f_ts) when the request records rows."""
    n_w, n_p, n_u, N = req.desc.loop.n_w, abi.P.size, N_U, st.x.shape[1]
    n_steps = req.n_steps
    stages = max(len(m.tableau.c) for m in INTEGRATORS if m.explicit)
    work = np.empty(n_w * N + ((3 + stages) * n_w + n_p + n_u + 7) * BLOCK)
    rec = req.record_every is not None
    every = int(req.record_every) if rec else max(1, n_steps)
    chunk = max(1, CHUNK_STEPS // every) * every
    parts, done, bar = [], 0, None
    if req.progress and n_steps > chunk:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=n_steps, unit="step", unit_scale=True, file=sys.stderr, leave=False)
    # a first call of 0 steps checks and folds the start points, and tells a fault at the
    # start (fault step 0) from one at the first step
    for k, m in enumerate([0, *[min(chunk, n_steps - s) for s in range(0, n_steps, chunk)]]):
        before = st.status.copy()
        rows = m // every + 2 if rec else 0
        rt, rx, ru, rf = (np.empty(rows), np.empty((rows, n_w, N)), np.empty((rows, n_u, N)),
                          np.empty((rows, N))) if rec else (None,) * 4
        xf, sd = np.empty((n_w, N)), np.zeros(N, dtype=np.int64)
        lanes = abi.fill(abi.LANES, False, n_lanes=N, x0=_ptr(st.x), p=_ptr(st.p), limits=_ptr(req.limits),
                         resume=int(k > 0))
        opt = abi.fill(abi.FIXED, False, step0=done, dt=float(req.dt), n_steps=m,
                       integrator=INTEGRATOR_ID[req.integrator], record_every=every)
        out_rows = abi.fill(abi.LANE_ROWS, False, rec_t=_ptr(rt), rec_x=_ptr(rx), rec_u=_ptr(ru), rec_f=_ptr(rf),
                            max_rows=rows, n_rows=0, x_final=_ptr(xf), steps_done=_ptr(sd, _L),
                            status=_ptr(st.status, _I), peaks=_ptr(st.peaks), saturated=_ptr(st.saturated, _L))
        code = run(ctypes.byref(lanes), ctypes.byref(opt), ctypes.byref(out_rows), _ptr(work))
        if code != SimStatus.OK:
            raise InputError(f"simulate_many: the C loop refused its arguments ({SimStatus(code).short})")
        ok = before == SimStatus.OK
        new = ok & (st.status != SimStatus.OK)
        st.fault_step[new] = done + sd[new] + (1 if k > 0 else 0)
        st.steps[ok] += sd[ok]
        st.x = np.where(ok[None, :], xf, st.x)
        if rec:
            keep = slice(0 if k == 0 else 1, out_rows.n_rows)  # a continued call's first row repeats the last one
            parts.append((rt[keep], rx[keep], ru[keep], rf[keep]))
        done += m
        if bar is not None:
            bar.update(m)
        if not (st.status == SimStatus.OK).any():
            break
    if bar is not None:
        bar.close()
    return parts
