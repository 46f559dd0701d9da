"""Run stage: one request of a run, its arguments checked and its defaults filled once.

``resolve(model, scenario, kind, **user_args)`` is the pipeline's first step for every
front-end (``simulate``, ``simulate_sampled``, ``simulate_many``, ``scan``): the horizon
and step (from the scenario's options when not given), the integrator (an adaptive one
when only a tolerance is given), the row spacing, the tolerances, the reference, the
initial state, the refusal of an unsafe design or of a step beyond the method's
stability bound (unless ``force``), and the raster's voltage. Bad input raises
InputError naming the argument as the command line spells it (``--t-end``, ``--dt``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Union

import numpy as np

from afmgen import abi
from afmgen.design import safety
from afmgen.design.safety import stability_fingerprint
from afmgen.errors import InputError
from afmgen.physics.model import raster_voltage_need, shortest_line_period
from afmgen.run import adaptive as ad
from afmgen.run.build import checked
from afmgen.run.derived import cached
from afmgen.run.record import RunRecord, record
from afmgen.modelfile import facts
from afmgen.modelfile.schema import INTEGRATORS
from afmgen.modelfile.types import ModelFile

if TYPE_CHECKING:
    from afmgen.design.description import Description

# What the run stage reads of a scenario: its Description, or the run-time record of it
# (afmgen.run.record), which a run on a warm cache reads from disk instead of designing.
Described = Union["Description", RunRecord]

REFERENCES = ("zero", "raster")
KINDS = ("continuous", "sampled", "ensemble")
MAX_STEPS = 10**9  # default budget of trial steps of an adaptive run
EXPLICIT = tuple(m.name for m in facts.INTEGRATORS if m.explicit)  # the ensemble's methods


@dataclass(frozen=True)
class _UserArgs:
    """The arguments a front-end passes on, as given (None: the default)."""

    reference: Any = "zero"
    t_end: Any = None
    dt: Any = None
    integrator: Any = None
    record_every: Any = None
    x0: Any = None
    progress: bool = False
    force: bool = False
    scan: Any = None  # (mode, grid (3, ny, nx), geometry (x0, y0, dx, dy) m, p) of the imaging loop
    rtol: Any = None
    atol: Any = None
    max_steps: Any = None
    quick_build: bool = False


@dataclass(frozen=True, eq=False)
class RunRequest:
    """A run, checked and complete: what the drivers read instead of their arguments.

    ``t_end``, ``dt`` [s] as given or defaulted (``n_steps`` = round(t_end / dt); for a
    sampled run ``n_steps`` counts samples of ``Ts`` [s]); ``record_every`` steps (samples
    for a sampled run; None: no rows, an ensemble only); ``rtol`` (1), ``atol`` [m] and
    ``max_steps`` only for an adaptive integrator; ``x0`` the initial state (None for a
    sampled run or an ensemble, which take theirs elsewhere); ``h_stable`` [s] the
    method's largest stable step on the linearised loop (NaN for a sampled run);
    ``limits`` the C loop's run-time limits (afmgen.abi.LIMITS)."""

    model: ModelFile
    scenario: str
    kind: str
    desc: Described
    reference: str
    t_end: float
    dt: float
    integrator: str
    record_every: int | None
    n_steps: int
    x0: np.ndarray | None
    limits: np.ndarray
    h_stable: float
    rtol: float | None = None
    atol: float | None = None
    max_steps: int | None = None
    force: bool = False
    progress: bool = False
    quick_build: bool = False
    scan: tuple | None = None
    Ts: float | None = None

    @property
    def adaptive(self) -> bool:
        return facts.INTEGRATOR[self.integrator].adaptive

    @property
    def observer(self) -> str | None:
        return self.model.scenario(self.scenario).observer


def resolve(model: ModelFile, scenario: str, kind: str = "continuous", **user_args) -> RunRequest:
    """The checked, complete request of a ``kind`` run (``KINDS``) of ``scenario``:
    ``user_args`` are the keyword arguments of :func:`afmgen.run.runtime.simulate` (None
    or absent: the default); a sampled run and an ensemble take the ones they share with
    it. InputError (one line, naming the argument) for bad input, an unsafe design or an
    unstable step (unless ``force``); TypeError for an unknown argument."""
    if kind not in KINDS:
        raise ValueError(f"kind: must be one of {', '.join(KINDS)}, got {kind!r}")
    args = _UserArgs(**user_args)
    sc = model.scenario(scenario)
    if kind == "sampled":
        return _sampled(model, scenario, args)
    t_end = sc.options.t_end if args.t_end is None else args.t_end
    dt = sc.options.dt if args.dt is None else args.dt
    _check_times(t_end, dt)
    if kind == "ensemble":
        return _ensemble(model, scenario, args, t_end, dt)
    return _continuous(model, scenario, args, t_end, dt)


def _continuous(model: ModelFile, scenario: str, args: _UserArgs, t_end: float, dt: float) -> RunRequest:
    sim = model.scenario(scenario).options
    integrator = _integrator(sim, args.integrator, args.rtol)
    adaptive = facts.INTEGRATOR[integrator].adaptive
    tol = (None, None, None)
    if adaptive:
        tol = tolerances(sim, args.rtol, args.atol, args.max_steps)
    elif args.rtol is not None or args.atol is not None or args.max_steps is not None:
        what = "--rtol" if args.rtol is not None else "--atol" if args.atol is not None else "--max-steps"
        raise InputError(f"{what}: only with an adaptive integrator ({', '.join(facts.ADAPTIVE)}); {integrator} steps "
                         f"at the fixed --dt")
    record_every = _record_every(sim.record_every if args.record_every is None else args.record_every)
    if model.scenario(scenario).observer and not facts.INTEGRATOR[integrator].observers:
        raise InputError(f"--integrator: {integrator} {facts.STATE_FEEDBACK_ONLY}; use etd3")
    _check_reference(model, args.reference, raster_check=args.scan is None)
    # what the run reads of the description: from the disk cache when this model file and
    # afmgen's design code were described before (afmgen.run.record), else designed now
    desc = record(model, scenario, scan=args.scan[0] if args.scan else None)
    x0 = desc.x0 if args.x0 is None else np.asarray(args.x0, dtype=float)
    if x0.shape != (desc.loop.n_w,):
        raise InputError(f"x0: must have {desc.loop.n_w} entries (x_t, v_t, x_p, v_p, observer states, amplifier), "
                         f"got shape {x0.shape}")
    n_steps = _n_steps(t_end, dt)
    h_stable = _refuse_unstable(desc, integrator, dt, args.force, check_step=not adaptive)
    return RunRequest(model, scenario, "continuous", desc, args.reference, t_end, dt, integrator, record_every, n_steps,
                      x0, _limits(sim), h_stable, *tol, force=args.force, progress=args.progress,
                      quick_build=args.quick_build, scan=args.scan)


def _sampled(model: ModelFile, scenario: str, args: _UserArgs) -> RunRequest:
    from afmgen.design.description import describe  # noqa: PLC0415  (the firmware needs the full description)

    sc = model.scenario(scenario)
    sim, Ts = sc.options, float(sc.Ts)
    t_end = sim.t_end if args.t_end is None else args.t_end
    dt = sim.dt if args.dt is None else args.dt
    _check_time("--t-end", t_end, Ts, f">= Ts = {Ts:g}")
    _check_time("--dt", dt)
    if not t_end / Ts < 2**62:
        raise InputError(f"--t-end: the number of samples --t-end / Ts must be below 2**62, got {t_end / Ts:.3g}")
    _check_reference(model, args.reference, raster_check=True)
    record_every = args.record_every
    if record_every is None:  # the [simulation] row spacing in time, at least one sample
        record_every = max(1, int(round(sim.record_every * sim.dt / Ts)))
    record_every = _record_every(record_every)
    desc = describe(model, scenario)
    safety.refuse(checked(desc, firmware=True), "build", args.force)  # an unstable sampled loop, unless force
    return RunRequest(model, scenario, "sampled", desc, args.reference, t_end, dt, "rk4", record_every,
                      int(round(t_end / Ts)), None, _limits(sim), float("nan"), force=args.force,
                      progress=args.progress, Ts=Ts)


def _ensemble(model: ModelFile, scenario: str, args: _UserArgs, t_end: float, dt: float) -> RunRequest:
    from afmgen.design.description import describe  # noqa: PLC0415

    sc = model.scenario(scenario)
    integrator = args.integrator
    if integrator is None:  # the ensemble steps at a fixed dt: the scenario's fixed-step method, if explicit
        integrator = sc.fixed_integrator if sc.fixed_integrator in EXPLICIT else "rk4"
    if integrator not in EXPLICIT:
        raise InputError(f"--integrator: the ensemble runs the explicit methods {', '.join(EXPLICIT)}, got {integrator!r}")
    record_every = _record_every(args.record_every, optional=True)
    n_steps = _n_steps(t_end, dt)
    desc = describe(model, scenario)
    if args.reference is not None:  # None: per-trajectory parameters, no named reference
        _check_reference(model, args.reference, raster_check=True)
    h_stable = _refuse_unstable(desc, integrator, dt, args.force, check_step=True)
    return RunRequest(model, scenario, "ensemble", desc, args.reference, t_end, dt, integrator, record_every, n_steps,
                      None, _limits(sc.options), h_stable, force=args.force, progress=args.progress)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_time(name: str, val, least: float = 0.0, what: str = "") -> None:
    """InputError unless ``val`` is a finite number of seconds > 0 and >= ``least``
    (``what`` names that bound in the message)."""
    if not (_is_number(val) and np.isfinite(val) and val > 0 and val >= least):
        raise InputError(f"{name}: must be a finite number {what or '> 0'} s, got {val!r}")


def _check_times(t_end, dt) -> None:
    for name, val in (("--t-end", t_end), ("--dt", dt)):
        _check_time(name, val)
    if dt > t_end:
        raise InputError(f"--dt: must be <= --t-end ({t_end} s), got {dt}")


def _n_steps(t_end: float, dt: float) -> int:
    if not t_end / dt < 2**62:
        raise InputError(f"--t-end/--dt: the number of steps must be below 2**62, got {t_end / dt:.3g}")
    return int(round(t_end / dt))


def _integrator(sim, integrator: str | None, rtol) -> str:
    """The method: the argument, else the scenario's; --rtol alone picks the adaptive
    method of the scenario's kind (etd3 for imex, else dopri54)."""
    if integrator is None and rtol is not None and not facts.INTEGRATOR[sim.integrator].adaptive:
        integrator = "dopri54" if sim.integrator != "imex" else "etd3"
    integrator = sim.integrator if integrator is None else integrator
    if integrator not in INTEGRATORS:
        raise InputError(f"--integrator: must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    return integrator


def tolerances(sim, rtol, atol, max_steps) -> tuple[float, float, int]:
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


def _record_every(value, optional: bool = False) -> int | None:
    """The rows' spacing in steps, checked (``optional``: None is allowed, and kept)."""
    if optional and value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value < 2**62:
        raise InputError(f"--record-every: must be {'None or ' if optional else ''}an integer in [1, 2**62), got {value!r}")
    return int(value)


def _check_reference(model: ModelFile, reference, raster_check: bool) -> None:
    if reference not in REFERENCES:
        raise InputError(f"--reference: must be one of {', '.join(REFERENCES)}, got {reference!r}")
    if reference == "raster" and raster_check:
        check_raster_voltage(model)


# Units a raster amplitude may have been written in by mistake, tried in this order for the
# hint of an amplitude no amplifier setting can drive. Only a value of at least
# AMPLITUDE_IN_OTHER_UNIT m gets one: below it the amplitude is a real length in m.
AMPLITUDE_UNITS = (("nm", 1e-9), ("um", 1e-6), ("mm", 1e-3))
AMPLITUDE_IN_OTHER_UNIT = 1e-3  # m
SMALLEST_AMPLITUDE = 1e-9  # m: a hint never suggests a scan narrower than this


def check_raster_voltage(model: ModelFile) -> None:
    """InputError when the raster of the model file needs more voltage on x than the
    amplifier delivers (:func:`afmgen.physics.model.raster_voltage_need`, a lower bound):
    no controller can follow that scan, so it is refused before any computation. The
    message names the shortest line period that works, or, when holding the piezotube at
    x_p = amplitude_x alone needs more than the amplifier delivers, says that no line
    period can work, gives the largest amplitude, and asks whether the amplitude was
    written in nm (um, mm)."""
    ras, u_amp = model.raster, model.amplifier.u_max[0]
    A, period = ras.amplitude_x, ras.line_period
    need = raster_voltage_need(model.plant, A, period)
    if not need > u_amp:
        return
    shortest = shortest_line_period(model.plant, A, u_amp)
    if np.isfinite(shortest):
        raise InputError(
            f"reference.raster: line_period = {period:g} s with amplitude_x = {A:g} m needs at "
            f"least {need:.4g} V on x ((k_p A + c_p 4 A/line_period)/T), beyond amplifier.u_max = {u_amp:g} V; "
            f"use line_period >= {shortest:.3g} s or a smaller amplitude_x")
    k_p, T = model.plant.k_p[0], model.plant.T[0]
    head = (f"reference.raster: amplitude_x = {A:g} m is beyond what the amplifier can drive on x at any line_period: "
            f"holding x_p = amplitude_x alone needs k_p A/T = {k_p * A / T:.4g} V, amplifier.u_max = {u_amp:g} V "
            f"(amplitude_x must be below {T * u_amp / k_p:.4g} m)")
    if A >= AMPLITUDE_IN_OTHER_UNIT:
        for unit, factor in AMPLITUDE_UNITS:
            a = A * factor
            if a >= SMALLEST_AMPLITUDE and not raster_voltage_need(model.plant, a, period) > u_amp:
                raise InputError(f"{head}: given in {unit}? {A:g} {unit} = {a:g} m")
    raise InputError(f"{head}; use a smaller amplitude_x or a larger amplifier.u_max")


def _limits(sim) -> np.ndarray:
    return abi.LIMITS.vector(contact_gap=sim.contact_gap, state_bound=sim.state_bound)


def _refuse_unstable(desc: Described, integrator: str, dt: float, force: bool, check_step: bool) -> float:
    """The largest stable step [s] of ``integrator`` on the loop; InputError, unless
    ``force``, for an unsafe design (afmgen.design.safety, as the build refuses it) and,
    with ``check_step``, for a ``dt`` beyond that step."""
    safety.refuse(checked(desc, firmware=False), "build", force)
    h_stable, _ = stable_step(desc, integrator)
    if check_step and dt > h_stable and not force:
        raise InputError(
            f"--dt: {dt:g} s is beyond the stability bound of {integrator} on this closed loop "
            f"(largest stable step {h_stable:.4g} s); use a smaller --dt, another --integrator, or --force")
    return h_stable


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
    a = cached([key, code, "abscissa"], lambda: safety.abscissa(desc))
    if method.name == "etd3":  # J itself is integrated exactly: the linearised loop is stable at every step
        return float("inf"), float(a)
    integrator = method.fixed or integrator  # DOPRI54 steps with the dopri5 tableau
    h = cached([key, code, "largest_stable_step", integrator], lambda: _largest_stable_step(J, L, integrator))
    return float(h), float(a)
