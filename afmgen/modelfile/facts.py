"""Facts shared by the Python side and the generated C, each stated once.

The templates (sim.h/.c, main.c, wrapper.py, ctrl.h/.c) receive these tables as data and
``afmgen.run.runtime`` reads its texts from here, so a status number, an integrator id or a
state unit is never spelled twice. Pure data: no import beyond the tableaux.

* ``SimStatus``: codes returned by ``<p>_simulate`` (``<P>_SIM_<NAME>`` in ``<p>_sim.h``).
* ``CtrlStatus``: codes returned by the firmware step ``<q>_step`` (``<Q>_CTRL_<NAME>`` in
  ``<q>_ctrl.h``; ``<q>`` is ``<p>`` or ``<p>_f32``).
* ``INTEGRATORS``: the run-time integrator ids, the explicit tableaux of
  ``afmgen.modelfile.tableaux`` in their order, then IMEX, then the adaptive methods
  (``<P>_SIM_<NAME>``); ``FIXED_STEP`` and ``ADAPTIVE`` name the two kinds.
* ``PLANT_STATES``, ``REFERENCE_STATES``, ``observer_unit``: names and SI units of the
  state, reference and observer components (three entries each, axes x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from afmgen.modelfile.tableaux import INTEGRATORS as _TABLEAUX
from afmgen.modelfile.tableaux import Tableau


class SimStatus(IntEnum):
    """Return codes of the simulation loop ``<p>_simulate``. Each member carries
    ``short`` (a few words: the generated wrapper's STATUS), ``text`` (one line for the
    user: afmgen.run.runtime.STATUS_TEXT) and ``comment`` (the C header's, on the macro)."""

    def __new__(cls, value: int, short: str, text: str, comment: str):
        obj = int.__new__(cls, value)
        obj._value_ = value
        obj.short, obj.text, obj.comment = short, text, comment
        return obj

    OK = 0, "ok", "ok", ""
    NONFINITE = (
        1, "non-finite state",
        "non-finite state (NaN or inf), likely a step beyond the method's stability bound (forced) or an unstable loop",
        "a state became NaN or infinite",
    )
    CONTACT = (
        2, "jump-to-contact",
        "jump-to-contact: the tip-sample gap z_b + x_tz fell below simulation.contact_gap "
        "(the attraction won over the cantilever and the controller)",
        "tip-sample gap z_b + x_tz fell to limits[0] or below",
    )
    DIVERGED = (
        3, "divergence",
        "divergence: |x_t| or |x_p| exceeded simulation.state_bound, likely an unstable loop or step",
        "|x_t| or |x_p| exceeded limits[1]",
    )
    BAD_ARGUMENT = (
        4, "bad argument", "bad argument to the C loop",
        "dt not a finite positive number, n_steps < 0, record_every < 1, an unknown integrator, or "
        "(IMEX) dt so large that I - h gamma L is singular in double",
    )
    KERNEL_ERROR = (
        5, "kernel error", "a generated CasADi kernel returned an error code (the state is the one the failed step started from)",
        "a CasADi kernel (<p>_kernels.c) returned nonzero; x_final is the state the failed step started from",
    )
    STEP_BUDGET = (
        6, "step budget exhausted",
        "step budget exhausted: the adaptive integrator used --max-steps steps (accepted and rejected) before the end "
        "of the run; raise --max-steps or loosen --rtol/--atol",
        "adaptive: max_steps trial steps (accepted + rejected) used before the end",
    )
    STEP_UNDERFLOW = (
        7, "step size underflow",
        "step size underflow: the adaptive integrator's step fell below its smallest step without meeting --rtol/--atol "
        "(every trial non-finite or too inaccurate: an unstable loop, a singular force, or a tolerance below the "
        "double-precision round-off of this state)",
        "adaptive: the step fell below h_min (every trial rejected: non-finite or error above tolerance)",
    )


class CtrlStatus(IntEnum):
    """Return codes of the firmware step ``<q>_step``, OK first, then by severity.
    ``comment`` is the C header's, a format string: ``{which}`` (estimated/measured),
    ``{contact_gap}`` and ``{state_bound}`` (m, as text), ``{estimate}`` (the
    observer's extra case, or empty)."""

    def __new__(cls, value: int, comment: str):
        obj = int.__new__(cls, value)
        obj._value_ = value
        obj.comment = comment
        return obj

    OK = 0, ""
    SATURATED = 1, "|u_i| was clipped to u_max[i]"
    NONFINITE_INPUT = 2, "y or ref held NaN or inf: nothing updated, u = the previous u"
    OUT_OF_RANGE = (
        3,
        "the {which} state left the model's range: tip gap z_b + x_tz <= {contact_gap} m or "
        "|x_t|, |x_p| > {state_bound} m{estimate}; u is still computed (and clipped)",
    )


@dataclass(frozen=True)
class Integrator:
    """One run-time integrator: its id in the C loop, name, order, the explicit Butcher
    tableau (None for IMEX and the exponential method, written out in
    templates/sim.c.j2), and for an adaptive method (``adaptive``: steps chosen from
    rtol/atol) the fixed-step method of the same family (``fixed``), used where a fixed
    step is needed (the FMU's steps, the stability bound)."""

    id: int
    name: str
    order: int
    tableau: Tableau | None
    comment: str
    adaptive: bool = False
    fixed: str = ""
    observers: bool = True  # it integrates output-feedback loops too (auto: state feedback only)

    @property
    def explicit(self) -> bool:
        return self.tableau is not None and not self.adaptive


_N_TAB = len(_TABLEAUX)
_DOPRI5 = next(t for t in _TABLEAUX if t.name == "dopri5")
INTEGRATORS: tuple[Integrator, ...] = tuple(
    Integrator(i, t.name, t.order, t, f"explicit, order {t.order}, {len(t.c)} stage(s)") for i, t in enumerate(_TABLEAUX)
) + (
    Integrator(_N_TAB, "imex", 2, None, "IMEX ARS(2,2,2), order 2: loop Jacobian with u held implicit"),
    Integrator(_N_TAB + 1, "dopri54", 5, _DOPRI5, "adaptive Dormand-Prince 5(4), PI step control, dense output",
               adaptive=True, fixed="dopri5"),
    Integrator(_N_TAB + 2, "etd3", 3, None, "adaptive exponential RK (Cox-Matthews ETD3RK, embedded exponential "
               "midpoint), loop Jacobian exact, dyadic steps", adaptive=True, fixed="imex"),
    Integrator(_N_TAB + 3, "auto", 3, None, "adaptive: etd3, and dopri54 in the stretches where dopri54's "
               "stability-bounded step is the longer", adaptive=True, fixed="dopri5", observers=False),
)
# Why a method without ``observers`` refuses an observer loop (docs/integrators.md)
STATE_FEEDBACK_ONLY = ("is for state-feedback loops (dopri54's stability bound on an observer loop is far below "
                       "etd3's steps)")
INTEGRATOR_NAMES: tuple[str, ...] = tuple(m.name for m in INTEGRATORS)
INTEGRATOR_ID: dict[str, int] = {m.name: m.id for m in INTEGRATORS}
INTEGRATOR: dict[str, Integrator] = {m.name: m for m in INTEGRATORS}
RTOL_MIN = 1e-13  # smallest rtol of an adaptive method: below it the error estimate is round-off (~500 eps)
FIXED_STEP: tuple[str, ...] = tuple(m.name for m in INTEGRATORS if not m.adaptive)
ADAPTIVE: tuple[str, ...] = tuple(m.name for m in INTEGRATORS if m.adaptive)

# Plant state x = [x_t, v_t, x_p, v_p], component-major: each component holds the axes
# (x, y, z). The reference x* = [x_1*, x_2*] likewise.
PLANT_STATES: tuple[tuple[str, str], ...] = (("x_t", "m"), ("v_t", "m/s"), ("x_p", "m"), ("v_p", "m/s"))
PLANT_UNITS: tuple[str, ...] = tuple(u for _, u in PLANT_STATES for _ in range(3))
N_X = len(PLANT_UNITS)


def amplifier_states(loop) -> slice:
    """Where the amplifier's outputs u_a (one per axis, V) sit in a loop's state w =
    [x; xhat; u_a; zeta] (``loop``: its n_w, n_a and n_s; empty without a bandwidth)."""
    k = loop.n_w - loop.n_s - loop.n_a
    return slice(k, k + loop.n_a)
REFERENCE_STATES: tuple[tuple[str, str], ...] = (("x_1*", "m"), ("x_2*", "m/s"))
REFERENCE_UNITS: tuple[str, ...] = tuple(u for _, u in REFERENCE_STATES for _ in range(3))

# Observer components (afmgen.physics.observers.STATE_NAMES): positions m, velocities m/s; the
# remaining ones (sigma, sigma_1, sigma_2) are accelerations.
_OBSERVER_UNITS = {"xhat_1t": "m", "xhat_2t": "m/s", "xhat_1p": "m", "xhat_2p": "m/s"}


def observer_unit(name: str) -> str:
    """SI unit of the observer component ``name``."""
    return _OBSERVER_UNITS.get(name, "m/s^2")


def _check() -> None:
    for enum in (SimStatus, CtrlStatus):
        if [int(s) for s in enum] != list(range(len(enum))) or enum(0).name != "OK":
            raise AssertionError(f"{enum.__name__}: codes must be 0 (OK), 1, 2, ... without gaps")
    if [m.id for m in INTEGRATORS] != list(range(len(INTEGRATORS))) or len(set(INTEGRATOR_NAMES)) != len(INTEGRATORS):
        raise AssertionError("INTEGRATORS: ids must be 0, 1, 2, ... and names unique")


_check()
