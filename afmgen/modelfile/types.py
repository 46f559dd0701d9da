"""The typed, frozen form of a validated model file: what every later stage reads.

:func:`afmgen.modelfile.load_model` parses and validates the TOML once (``schema``) and
returns a :class:`ModelFile` of the dataclasses below. Per-axis quantities are 3-tuples
(x, y, z); every number is SI, with its unit in the field's comment. A scenario carries
its merged options (the model file's [simulation] defaults overridden by the scenario's
own ``integrator``/``dt``, and its firmware sample period ``Ts``), so no stage merges
them again.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, Mapping

Vec3 = tuple[float, float, float]


class FrozenDict(dict):
    """A read-only dict that pickles (the model travels to worker processes)."""

    def _readonly(self, *args, **kwargs):
        raise TypeError("a validated model is read-only; use afmgen.modelfile.with_changes")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = _readonly

    def __reduce__(self):
        return (FrozenDict, (dict(self),))


@dataclass(frozen=True)
class Plant:
    """Table 3.1, equations (2.1)-(2.4)."""

    m_t: float  # kg, tip mass
    m_p: Vec3  # kg, piezotube lumped mass
    k_t_star: Vec3  # N/m, scaled cantilever stiffness K_t* (2.10)
    k_p: Vec3  # N/m, piezotube stiffness
    c_t: Vec3  # N s/m, cantilever damping
    c_p: Vec3  # N s/m, piezotube damping
    T: Vec3  # N/V, piezotube transformation ratio
    r_t: float  # m, tip radius
    A_H: float  # J, attractive Hamaker constant
    R_H: float  # J m^6, repulsive Hamaker constant
    epsilon: float  # 1, singular-perturbation parameter


@dataclass(frozen=True)
class Initial:
    """Table 3.2 in the coordinates the thesis simulated."""

    x_t: Vec3  # m, tip position (z: height above z_b)
    v_t: Vec3  # m/s, tip velocity
    z_1: Vec3  # N, cantilever vibration force K_t (x_p - x_t)
    z_2: Vec3  # N/s, scaled vibration rate eps dz_1/dt


@dataclass(frozen=True)
class Weights:
    """Cost weights of a composite controller (Tables 3.3, 4.1)."""

    q_e1: float
    q_e2: float
    q_z1: float
    q_z2: float
    r: Vec3  # V^-2
    composite: str  # "derived" or "printed"


@dataclass(frozen=True)
class ObserverGains:
    """Tables 5.1 (combined) and 5.2 (cascaded); ``rho`` is 1 for the combined observer."""

    eps_h: float  # 1
    alpha: tuple[float, ...]
    beta: tuple[float, ...]
    literal: bool
    rho: float = 1.0  # 1


@dataclass(frozen=True)
class OutputFeedback:
    saturation_source: str  # a state-feedback scenario
    saturation_margin: float  # 1


@dataclass(frozen=True)
class Raster:
    amplitude_x: float  # m
    line_period: float  # s
    line_step_y: float  # m


@dataclass(frozen=True)
class Simulation:
    """Defaults of `afmgen simulate` (a scenario's merged options are of this type too)."""

    t_end: float  # s
    dt: float  # s
    integrator: str
    record_every: int
    contact_gap: float  # m
    state_bound: float  # m
    rtol: float | None = None  # 1, relative tolerance of the adaptive integrators (None: not set)
    atol: float | None = None  # m, their absolute tolerance on positions (None: rtol * 1 nm)


@dataclass(frozen=True)
class Firmware:
    Ts: float  # s, default sample period
    u_max: Vec3  # V
    law: str  # "thesis" or "dlqr"
    dlqr_weights: str
    eps_h_scale: float  # 1


@dataclass(frozen=True)
class Amplifier:
    """The piezo amplifier (docs/amplifier.md): the voltage it can deliver, and optionally
    its first-order bandwidth and slew-rate limit (None: absent)."""

    u_max: Vec3  # V, output range +-u_max per axis (inf: the thesis' unbounded amplifier)
    bandwidth: Vec3 | None  # Hz, -3 dB frequency of the first-order response
    slew_rate: Vec3 | None  # V/s, limit of |du/dt| (needs bandwidth)
    max_saturated_fraction: float  # 1, a run saturating longer than this fraction of its steps is flagged

    @property
    def dynamic(self) -> bool:
        """True when the amplifier has a state (a bandwidth): three more loop states."""
        return self.bandwidth is not None


@dataclass(frozen=True)
class Scan:
    """Imaging settings (docs/imaging.md): the force mode's PI loop on the measured or
    estimated force, z* = zeta + k_p e, dzeta/dt = k_i e with e = F - F_set clipped to
    +-force_error_limit, and the settling time at the first pixel before a frame."""

    force_setpoint: float  # N
    k_i: float  # m/(N s)
    k_p: float  # m/N
    force_error_limit: float  # N
    settle: float  # s


@dataclass(frozen=True)
class VerifyDomain:
    """Half-widths of the box D of `afmgen verify`."""

    e_1: Vec3  # m
    e_2: Vec3  # m/s
    z_1: Vec3  # N
    z_2: Vec3  # N/s


@dataclass(frozen=True)
class Scenario:
    """One scenario: a controller, an optional observer, and its merged options."""

    name: str
    controller: str  # "linear", "nonlinear" or "pd"
    observer: str | None  # "combined", "cascaded", or None for state feedback
    options: Simulation  # [simulation] with the scenario's integrator and dt
    Ts: float  # s, firmware sample period ([firmware] Ts unless the scenario sets it)

    @property
    def c_name(self) -> str:
        """C identifier prefix ("combined-hgo" -> "combined_hgo")."""
        return self.name.replace("-", "_")

    @property
    def fixed_integrator(self) -> str:
        """The fixed-step method where a fixed step is needed (the standalone main, the
        FMU, ensembles): the default integrator when it steps at a fixed dt, else the
        fixed-step method of its kind (dopri54: dopri5; etd3 and auto: imex for output
        feedback, whose observer is stiff, rk4 for state feedback)."""
        name = self.options.integrator
        if name in ("etd3", "auto"):
            return "imex" if self.observer else "rk4"
        return "dopri5" if name == "dopri54" else name


@dataclass(frozen=True)
class ModelFile:
    """A validated model file.

    ``name`` is the file name used in banners (never a full path) and ``sha256`` the hash
    of its bytes (for a variant made by :func:`afmgen.modelfile.with_changes`, of the base file
    and the changes). :meth:`parameters` returns the validated tables as plain data.
    ``weights`` and ``observers`` hold only the sections the file has: a controller or
    observer section that no scenario uses may be left out of the file, and its key is
    then simply absent (the schema refuses a file whose scenarios need a missing one).
    """

    name: str
    sha256: str
    plant: Plant
    initial: Initial
    weights: Mapping[str, Weights]  # "linear", "nonlinear": those of the file's [controller.*] sections
    pd_weights: str | None  # which of ``weights`` tunes the PD baseline (None without [controller.pd])
    observers: Mapping[str, ObserverGains]  # "combined", "cascaded": those of the file's [observer.*] sections
    output_feedback: OutputFeedback
    raster: Raster
    simulation: Simulation
    firmware: Firmware
    amplifier: Amplifier
    verify: VerifyDomain | None
    scan: Scan | None
    scenarios: Mapping[str, Scenario]
    _values: Mapping[str, Any] = field(repr=False, compare=False)

    def parameters(self) -> dict[str, Any]:
        """The validated tables (per-axis values as 3-tuples), a fresh copy."""
        return copy.deepcopy(dict(self._values))

    def scenario(self, name: str) -> Scenario:
        """The scenario called ``name``; InputError naming the known ones otherwise."""
        from afmgen.errors import InputError  # noqa: PLC0415

        if name not in self.scenarios:
            raise InputError(f"scenario: must be one of {', '.join(self.scenarios)}, got {name!r}")
        return self.scenarios[name]


def typed(name: str, sha256: str, values: dict[str, Any]) -> ModelFile:
    """Build the frozen :class:`ModelFile` from validated tables (``values["scenarios"]``
    maps a name to its checked entry: controller, observer (or None), and options)."""
    sim = Simulation(**values["simulation"])
    fw = Firmware(**values["firmware"])
    sc = {}
    for n, entry in values["scenarios"].items():
        opts = {k: v for k, v in entry.items() if k in ("integrator", "dt", "rtol", "atol")}
        merged = Simulation(**{**values["simulation"], **opts})
        sc[n] = Scenario(n, entry["controller"], entry["observer"], merged, entry.get("Ts", fw.Ts))
    ctrl = values.get("controller", {})
    return ModelFile(
        name=name,
        sha256=sha256,
        plant=Plant(**values["plant"]),
        initial=Initial(**values["initial"]),
        weights=FrozenDict({k: Weights(**ctrl[k]) for k in ("linear", "nonlinear") if k in ctrl}),
        pd_weights=ctrl["pd"]["weights"] if "pd" in ctrl else None,
        observers=FrozenDict({k: ObserverGains(**v) for k, v in values.get("observer", {}).items()}),
        output_feedback=OutputFeedback(**values["output_feedback"]),
        raster=Raster(**values["reference"]["raster"]),
        simulation=sim,
        firmware=fw,
        amplifier=Amplifier(**values["amplifier"]),
        verify=VerifyDomain(**values["verify"]) if "verify" in values else None,
        scan=Scan(**values["scan"]) if "scan" in values else None,
        scenarios=FrozenDict(sc),
        _values=FrozenDict(values),
    )
