"""Model files: load a TOML parameter set, validate every key, return plain data.

This is the first stage of the flow (model file -> model -> design -> codegen -> build ->
runtime -> analysis). Nothing downstream starts from an inconsistent description: every
key is checked here for presence, type, finiteness and physical range, and a violation
raises :class:`~afmgen.errors.InputError` with one line naming the file, the key and the
constraint.

The subsections of ``[observer]`` and ``[controller]`` are optional: a model needs only
those its scenarios use (a scenario's controller and observer, the section named by
``controller.pd.weights`` when a scenario uses the PD baseline, and the one named by
``firmware.dlqr_weights`` when ``firmware.law = "dlqr"``). A scenario that needs a missing
section is refused with one line naming both (:func:`check_sections`).
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from afmgen.errors import InputError
from afmgen.paths import DEFAULT_MODEL
from afmgen.modelfile.facts import INTEGRATOR, INTEGRATOR_NAMES, RTOL_MIN, STATE_FEEDBACK_ONLY
from afmgen.modelfile.types import ModelFile, typed

AXES = ("x", "y", "z")
INTEGRATORS = INTEGRATOR_NAMES  # afmgen.modelfile.facts.INTEGRATORS, in id order
CONTROLLERS = ("linear", "nonlinear", "pd")
OBSERVERS = ("combined", "cascaded")
COMPOSITE_FORMS = ("derived", "printed")
SCENARIO_KEYS = ("controller", "observer", "integrator", "dt", "Ts", "rtol", "atol")  # Ts: firmware sample period [s]
# Sections whose subsections may each be omitted when no scenario needs them (check_sections).
SECTIONS_OF_CHOICE = ("observer", "controller")


@dataclass(frozen=True)
class Key:
    """Schema entry of one key: its kind, unit and admissible range."""

    kind: str  # "pos", "pos_inf", "nonneg", "real", "unit_open", "fraction", "gt1", "int_pos", "choice", "bool", "hurwitz", "name"
    unit: str = ""
    per_axis: bool = False
    choices: tuple[str, ...] = ()
    length: int = 0  # "hurwitz": number of coefficients
    note: str = ""  # appended to the constraint in error messages
    optional: bool = False  # the key may be left out; it then takes ``default``
    default: Any = None

    def describe(self) -> str:
        text = self._describe()
        return f"{text} ({self.note})" if self.note else text

    def _polynomial(self) -> str:
        n = self.length
        terms = [f"s^{n}"] + [f"c_{k} s^{n - k}" if n - k > 1 else (f"c_{k} s" if n - k == 1 else f"c_{k}") for k in range(1, n + 1)]
        return " + ".join(terms)

    def _describe(self) -> str:
        return {
            "pos": "a finite number > 0",
            "pos_inf": "a number > 0 (inf: unbounded)",
            "fraction": "a number in [0, 1]",
            "nonneg": "a finite number >= 0",
            "real": "a finite number",
            "unit_open": "a number in (0, 1)",
            "gt1": "a finite number > 1",
            "bool": "true or false",
            "name": "a scenario name",
            "hurwitz": f"a list of {self.length} coefficients making {self._polynomial()} Hurwitz",
            "int_pos": "an integer >= 1",
            "choice": "one of " + ", ".join(repr(c) for c in self.choices),
        }[self.kind]


_PLANT = {
    "m_t": Key("pos", "kg"),
    "m_p": Key("pos", "kg", per_axis=True),
    "k_t_star": Key("pos", "N/m", per_axis=True),
    "k_p": Key("pos", "N/m", per_axis=True),
    "c_t": Key("nonneg", "N s/m", per_axis=True),
    "c_p": Key("nonneg", "N s/m", per_axis=True),
    "T": Key("pos", "N/V", per_axis=True),
    "r_t": Key("pos", "m"),
    "A_H": Key("pos", "J"),
    "R_H": Key("pos", "J m^6"),
    "epsilon": Key("unit_open", "1"),
}
_INITIAL = {
    "x_t": Key("real", "m", per_axis=True),
    "v_t": Key("real", "m/s", per_axis=True),
    "z_1": Key("real", "N", per_axis=True),
    "z_2": Key("real", "N/s", per_axis=True),
}


def _weights(composite: bool) -> dict[str, Key]:
    pd = "the weight matrices must be positive definite"
    keys = {
        "q_e1": Key("pos", note=pd),
        "q_e2": Key("pos", note=pd),
        "q_z1": Key("pos", note=pd),
        "q_z2": Key("pos", note=pd),
        "r": Key("pos", "V^-2", per_axis=True, note=pd),
    }
    if composite:
        keys["composite"] = Key("choice", choices=COMPOSITE_FORMS)
    return keys


_SCHEMA: dict[str, dict[str, Any]] = {
    "plant": _PLANT,
    "initial": _INITIAL,
    "observer": {
        "combined": {  # Table 5.1, (5.8)
            "eps_h": Key("unit_open", "1"),
            "alpha": Key("hurwitz", length=2),
            "beta": Key("hurwitz", length=3),
            "literal": Key("bool"),
        },
        "cascaded": {  # Table 5.2, (5.12)
            "eps_h": Key("unit_open", "1"),
            "rho": Key("gt1", "1"),
            "alpha": Key("hurwitz", length=3),
            "beta": Key("hurwitz", length=3),
            "literal": Key("bool"),
        },
    },
    "output_feedback": {
        "saturation_source": Key("name"),
        "saturation_margin": Key("gt1", "1"),
    },
    "controller": {
        "linear": _weights(True),
        "nonlinear": _weights(True),
        "pd": {"weights": Key("choice", choices=("nonlinear", "linear"))},
    },
    "reference": {
        "raster": {
            "amplitude_x": Key("nonneg", "m"),
            "line_period": Key("pos", "s"),
            "line_step_y": Key("real", "m"),
        }
    },
    "simulation": {
        "t_end": Key("pos", "s"),
        "dt": Key("pos", "s"),
        "integrator": Key("choice", choices=INTEGRATORS),
        "record_every": Key("int_pos"),
        "contact_gap": Key("pos", "m"),
        "state_bound": Key("pos", "m"),
        "rtol": Key("fraction", "1", optional=True),  # adaptive integrators only
        "atol": Key("nonneg", "m", optional=True),  # default rtol * 1 nm
    },
    "firmware": {  # the controller library generated/<scenario>/<s>_ctrl*.c (docs/firmware.md)
        "Ts": Key("pos", "s"),
        "u_max": Key("pos", "V", per_axis=True),
        "law": Key("choice", choices=("thesis", "dlqr")),
        "dlqr_weights": Key("choice", choices=("linear", "nonlinear")),
        "eps_h_scale": Key("pos", "1"),
    },
    "amplifier": {  # the piezo amplifier between the controller's output and the piezotube (docs/amplifier.md)
        "u_max": Key("pos_inf", "V", per_axis=True),
        "bandwidth": Key("pos", "Hz", per_axis=True, optional=True),
        "slew_rate": Key("pos", "V/s", per_axis=True, optional=True),
        "max_saturated_fraction": Key("fraction", "1", optional=True, default=0.01),
    },
}

# Optional sections: absent means defaults (documented where they are used).
_OPTIONAL: dict[str, dict[str, Any]] = {
    "scan": {  # imaging (`afmgen scan`, docs/imaging.md): the force mode's PI loop and the frame's settling
        "force_setpoint": Key("real", "N"),
        "k_i": Key("pos", "m/(N s)"),
        "k_p": Key("nonneg", "m/N"),
        "force_error_limit": Key("pos", "N"),
        "settle": Key("nonneg", "s"),
    },
    "verify": {  # the domain D of `afmgen verify`: a box of half-widths around the origin
        "e_1": Key("pos", "m", per_axis=True),
        "e_2": Key("pos", "m/s", per_axis=True),
        "z_1": Key("pos", "N", per_axis=True),
        "z_2": Key("pos", "N/s", per_axis=True),
    },
}


def _check_number(where: str, key: Key, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: must be {key.describe()}{_unit(key)}, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) or (key.kind == "pos_inf" and v == math.inf)):
        raise InputError(f"{where}: must be {key.describe()}{_unit(key)}, got {value!r}")
    ok = {
        "pos": v > 0,
        "pos_inf": v > 0,
        "fraction": 0 <= v <= 1,
        "nonneg": v >= 0,
        "real": True,
        "unit_open": 0 < v < 1,
        "gt1": v > 1,
    }[key.kind]
    if not ok:
        raise InputError(f"{where}: must be {key.describe()}{_unit(key)}, got {value!r}")
    return v


def _unit(key: Key) -> str:
    return f" [{key.unit}]" if key.unit else ""


def is_hurwitz(coeffs) -> bool:
    """Routh-Hurwitz test of s^n + c_1 s^(n-1) + ... + c_n, n <= 3."""
    c = [float(x) for x in coeffs]
    if any(not math.isfinite(x) or x <= 0 for x in c):
        return False
    if len(c) == 3:
        return c[0] * c[1] > c[2]
    return len(c) in (1, 2)


def _check_value(where: str, key: Key, value: Any) -> Any:
    if key.kind == "name":
        if not isinstance(value, str) or not value:
            raise InputError(f"{where}: must be {key.describe()}, got {value!r}")
        return value
    if key.kind == "bool":
        if not isinstance(value, bool):
            raise InputError(f"{where}: must be {key.describe()}, got {value!r}")
        return value
    if key.kind == "hurwitz":
        ok = (
            isinstance(value, list)
            and len(value) == key.length
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
            and is_hurwitz(value)
        )
        if not ok:
            raise InputError(f"{where}: must be {key.describe()}, got {value!r}")
        return tuple(float(x) for x in value)
    if key.kind == "choice":
        if not isinstance(value, str) or value not in key.choices:
            raise InputError(f"{where}: must be {key.describe()}, got {value!r}")
        return value
    if key.kind == "int_pos":
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InputError(f"{where}: must be {key.describe()}, got {value!r}")
        return value
    if key.per_axis:
        if isinstance(value, list):
            if len(value) != 3:
                raise InputError(
                    f"{where}: must be one number or a list of 3 [x, y, z], got {len(value)} values"
                )
            return tuple(_check_number(f"{where}[{i}]", key, v) for i, v in enumerate(value))
        v = _check_number(where, key, value)
        return (v, v, v)
    return _check_number(where, key, value)


def _check_table(where: str, schema: dict[str, Any], table: Any, optional_tables: bool = False) -> dict[str, Any]:
    """Check ``table`` against ``schema``; with ``optional_tables`` a subsection (a nested
    table of the schema) may be absent, and is then absent from the result."""
    if not isinstance(table, dict):
        raise InputError(f"{where}: must be a table, got {type(table).__name__}")
    for k in table:
        if k not in schema:
            raise InputError(f"{where}.{k}: unknown key (allowed: {', '.join(schema)})")
    out = {}
    for k, spec in schema.items():
        path = f"{where}.{k}"
        if k not in table and optional_tables and not isinstance(spec, Key):
            continue
        if k not in table and isinstance(spec, Key) and spec.optional:
            out[k] = spec.default
            continue
        if k not in table:
            raise InputError(f"{path}: missing key")
        if isinstance(spec, Key):
            out[k] = _check_value(path, spec, table[k])
        else:
            out[k] = _check_table(path, spec, table[k])
    return out


def _check_scenarios(where: str, table: Any) -> dict[str, dict]:
    if not isinstance(table, dict) or not table:
        raise InputError(f"{where}: must be a non-empty table of scenarios")
    entries = {}
    for name, spec in table.items():
        path = f"{where}.{name}"
        if not name.replace("-", "").replace("_", "").isalnum() or not name[0].isalpha():
            raise InputError(f"{path}: scenario names must start with a letter and use [A-Za-z0-9_-]")
        if not isinstance(spec, dict):
            raise InputError(f"{path}: must be a table like {{ controller = \"nonlinear\" }}")
        for k in spec:
            if k not in SCENARIO_KEYS:
                raise InputError(f"{path}.{k}: unknown key (allowed: {', '.join(SCENARIO_KEYS)})")
        if "controller" not in spec:
            raise InputError(f"{path}.controller: missing key")
        ctrl = spec["controller"]
        if ctrl not in CONTROLLERS:
            raise InputError(
                f"{path}.controller: must be one of {', '.join(map(repr, CONTROLLERS))}, got {ctrl!r}"
            )
        obs = spec.get("observer")
        if obs is not None and obs not in OBSERVERS:
            raise InputError(f"{path}.observer: must be one of {', '.join(map(repr, OBSERVERS))}, got {obs!r}")
        opts = {}
        if "integrator" in spec:
            opts["integrator"] = _check_value(f"{path}.integrator", Key("choice", choices=INTEGRATORS), spec["integrator"])
        for k in ("dt", "Ts"):
            if k in spec:
                opts[k] = _check_value(f"{path}.{k}", Key("pos", "s"), spec[k])
        if "rtol" in spec:
            opts["rtol"] = _check_rtol(f"{path}.rtol", _check_value(f"{path}.rtol", Key("fraction", "1"), spec["rtol"]))
        if "atol" in spec:
            opts["atol"] = _check_value(f"{path}.atol", Key("nonneg", "m"), spec["atol"])
        entries[name] = {"controller": ctrl, "observer": obs, **opts}
    return entries


def _check_rtol(where: str, rtol: float) -> float:
    if not RTOL_MIN <= rtol < 1:
        raise InputError(f"{where}: must be in [{RTOL_MIN:g}, 1) (below it the error estimate is double-precision "
                         f"round-off), got {rtol!r}")
    return rtol


def parse_model(text: str, name: str = "<string>") -> ModelFile:
    """Validate a model given as TOML text; ``name`` prefixes every error message."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{name}: not valid TOML ({exc})") from None
    for k in raw:
        if k not in _SCHEMA and k not in _OPTIONAL and k != "scenarios":
            raise InputError(f"{name}: {k}: unknown key (allowed: {', '.join([*_SCHEMA, *_OPTIONAL, 'scenarios'])})")
    values = {}
    for section, schema in _SCHEMA.items():
        choice = section in SECTIONS_OF_CHOICE
        if section not in raw and not choice:
            raise InputError(f"{name}: {section}: missing key")
        try:
            values[section] = _check_table(section, schema, raw.get(section, {}), optional_tables=choice)
        except InputError as exc:
            raise InputError(f"{name}: {exc}") from None
    for section, schema in _OPTIONAL.items():
        if section in raw:
            try:
                values[section] = _check_table(section, schema, raw[section])
            except InputError as exc:
                raise InputError(f"{name}: {exc}") from None
    if "scenarios" not in raw:
        raise InputError(f"{name}: scenarios: missing key")
    try:
        values["scenarios"] = scenarios = _check_scenarios("scenarios", raw["scenarios"])
        src = values["output_feedback"]["saturation_source"]
        if src not in scenarios or scenarios[src]["observer"] is not None:
            raise InputError(
                f"output_feedback.saturation_source: must name a state-feedback scenario "
                f"({', '.join(n for n, e in scenarios.items() if e['observer'] is None)}), got {src!r}"
            )
        _check_consistency(values)
        for sc_name, entry in scenarios.items():  # a method for state feedback only, on an observer loop
            integ = entry.get("integrator", values["simulation"]["integrator"])
            if entry["observer"] is not None and not INTEGRATOR[integ].observers:
                if "integrator" in entry:
                    raise InputError(f"scenarios.{sc_name}.integrator: {integ} {STATE_FEEDBACK_ONLY}; use 'etd3'")
                raise InputError(f"simulation.integrator: {integ} is for state-feedback loops, and scenario "
                                 f"{sc_name!r} has an observer; set its own integrator (e.g. 'etd3')")
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None
    digest = hashlib.sha256(text.encode()).hexdigest()
    return typed(name, digest, values)


def _check_consistency(values: dict[str, Any]) -> None:
    sim = values["simulation"]
    if sim.get("rtol") is not None:
        _check_rtol("simulation.rtol", sim["rtol"])
    if sim["dt"] > sim["t_end"]:
        raise InputError(f"simulation.dt: must be <= simulation.t_end ({sim['t_end']} s), got {sim['dt']}")
    amp = values["amplifier"]
    if amp["slew_rate"] is not None and amp["bandwidth"] is None:
        raise InputError("amplifier.slew_rate: needs amplifier.bandwidth (the slew limit bounds the rate of "
                         "the first-order amplifier's output)")
    check_sections(values)
    check_plausible(values)


@dataclass(frozen=True)
class Plausible:
    """Physically plausible range of a key, wide enough for every real AFM (and the test
    models), narrow enough to catch a value written in the wrong unit; ``scales`` are
    the units the value is likely to have been written in, as (name, factor to SI)."""

    lo: float  # 0: no lower bound
    hi: float
    what: str
    scales: tuple[tuple[str, float], ...] = ()
    magnitude: bool = False  # the range bounds |value| (a signed quantity)

    def describe(self, unit: str) -> str:
        if self.magnitude:
            return f"|{self.what}| <= {self.hi:g} {unit}"
        if self.lo == 0:
            return f"{self.what} in (0, {self.hi:g}] {unit}"
        return f"{self.what} in [{self.lo:g}, {self.hi:g}] {unit}"

    def contains(self, v: float) -> bool:
        a = abs(v) if self.magnitude else v
        return self.lo <= a <= self.hi and (self.magnitude or a > 0)


_LENGTH_SMALL = (("nm", 1e-9), ("pm", 1e-12), ("um", 1e-6), ("mm", 1e-3))
_MASS = (("g", 1e-3), ("mg", 1e-6), ("ug", 1e-9), ("ng", 1e-12))
# (section, key) -> range; checked by check_plausible after the per-key checks.
PLAUSIBLE: dict[tuple[str, str], Plausible] = {
    ("simulation", "contact_gap"): Plausible(1e-12, 1e-8, "contact gap", _LENGTH_SMALL),
    ("simulation", "state_bound"): Plausible(1e-8, 1e-1, "state bound", (("mm", 1e-3), ("um", 1e-6), ("nm", 1e-9))),
    ("plant", "A_H"): Plausible(1e-21, 1e-17, "Hamaker constant", (("1e-19 J", 1e-19), ("zJ", 1e-21))),
    ("plant", "R_H"): Plausible(1e-80, 1e-60, "repulsive Hamaker constant", (("1e-70 J m^6", 1e-70), ("J nm^6", 1e-54))),
    # no lower bound: the test models shrink r_t to 1 fm to switch the force off
    ("plant", "r_t"): Plausible(0.0, 1e-5, "tip radius", _LENGTH_SMALL),
    ("plant", "m_t"): Plausible(1e-15, 1e-9, "tip mass", _MASS),
    ("plant", "m_p"): Plausible(1e-6, 1.0, "piezotube mass", _MASS),
    ("plant", "k_t_star"): Plausible(1e-4, 1e4, "scaled cantilever stiffness", (("N/mm", 1e3), ("pN/nm", 1e-3))),
    ("plant", "k_p"): Plausible(1e2, 1e10, "piezotube stiffness", (("N/um", 1e6), ("N/mm", 1e3), ("N/nm", 1e9))),
    ("plant", "T"): Plausible(1e-4, 1e4, "piezotube transformation ratio", (("mN/V", 1e-3), ("kN/V", 1e3))),
    ("initial", "x_t"): Plausible(0.0, 1e-6, "initial tip position", _LENGTH_SMALL, magnitude=True),
    ("amplifier", "u_max"): Plausible(1e-3, 1e4, "amplifier output range", (("mV", 1e-3), ("kV", 1e3))),
    ("amplifier", "bandwidth"): Plausible(1.0, 1e9, "amplifier bandwidth", (("kHz", 1e3), ("MHz", 1e6))),
    ("amplifier", "slew_rate"): Plausible(1.0, 1e12, "amplifier slew rate", (("V/us", 1e6), ("V/ms", 1e3))),
}


def _axis_where(where: str, values: tuple[float, ...], i: int) -> str:
    """``where`` for a per-axis value written as one number, ``where[i]`` otherwise."""
    return where if len(set(values)) == 1 else f"{where}[{i}]"


def _scale_hint(p: Plausible, v: float, unit: str) -> str:
    for name, factor in p.scales:
        if p.contains(v * factor):
            return f"given in {name}? {v:g} {name} = {v * factor:g} {unit}"
    return f"{unit} expected"


def _range_error(where: str, key: Key, p: Plausible, v: float) -> InputError:
    return InputError(f"{where}: {v:g} {key.unit} is outside the plausible {p.describe(key.unit)}: "
                      f"{_scale_hint(p, v, key.unit)}")


def _check_ranges(values: dict[str, Any], keys: list[tuple[str, str]]) -> None:
    for section, name in keys:
        p, key, value = PLAUSIBLE[(section, name)], _SCHEMA[section][name], values[section][name]
        if value is None:  # an optional key left out
            continue
        axes = value if isinstance(value, tuple) else (value,)
        for i, v in enumerate(axes):
            if key.kind == "pos_inf" and v == math.inf:  # unbounded on purpose
                continue
            if not p.contains(v):
                raise _range_error(_axis_where(f"{section}.{name}", axes, i), key, p, v)


def z_b_of(A_H: float, R_H: float) -> float:
    """Force equilibrium (2.4) [m]: z_b = (R_H / (30 A_H))^(1/6), for the plausibility checks
    and their messages only (the design's z_b is the exactly rounded one of
    afmgen.physics.model.Tip; this one must not import mpmath, which a run on a warm cache
    never loads)."""
    return (R_H / (30.0 * A_H)) ** (1.0 / 6.0)


def check_plausible(values: dict[str, Any]) -> None:
    """InputError, one line naming the key, the plausible range and the likely unit
    mistake, for a validated value that no AFM has: the reference lengths of
    ``[simulation]`` first, then the force equilibrium z_b against the contact gap, the
    plant's constants, and the initial state (inside ``simulation.state_bound``, tip and
    derived piezotube, and outside contact)."""
    sim, plant, init = values["simulation"], values["plant"], values["initial"]
    _check_ranges(values, [("simulation", "contact_gap"), ("simulation", "state_bound")])
    gap, bound = sim["contact_gap"], sim["state_bound"]
    z_b = z_b_of(plant["A_H"], plant["R_H"])
    if not z_b > gap:
        raise InputError(
            f"plant.A_H, plant.R_H: z_b = (R_H / (30 A_H))^(1/6) = {z_b:.2g} m is not above "
            f"simulation.contact_gap = {gap:g} m: A_H in J (1e-19 scale) and R_H in J m^6 (1e-70 scale)?")
    _check_ranges(values, [("plant", k) for k in ("A_H", "R_H", "r_t", "m_t", "m_p", "k_t_star", "k_p", "T")])
    x_t, z_1 = init["x_t"], init["z_1"]
    for i, v in enumerate(x_t):
        if not abs(v) <= bound:
            hint = _scale_hint(Plausible(0.0, bound, "", _LENGTH_SMALL, magnitude=True), v, "m")
            raise InputError(f"{_axis_where('initial.x_t', x_t, i)}: |x_t| = {abs(v):g} m is outside "
                             f"simulation.state_bound = {bound:g} m: {hint}")
    for i, (xt, z1) in enumerate(zip(x_t, z_1)):
        k_t = plant["k_t_star"][i] / plant["epsilon"] ** 2
        x_p = xt + z1 / k_t
        if not abs(x_p) <= bound:
            raise InputError(
                f"{_axis_where('initial.z_1', z_1, i)}: the piezotube's initial position |x_p| = |x_t + z_1/K_t| "
                f"= {abs(x_p):.3g} m (K_t = k_t_star/epsilon^2 = {k_t:.3g} N/m) is outside simulation.state_bound "
                f"= {bound:g} m: z_1 is a force in N (1e-8 N = 10 nN)?")
    if not z_b + x_t[2] > gap:
        raise InputError(
            f"initial.x_t[2]: the initial tip-sample gap z_b + x_t,z = {z_b + x_t[2]:.3g} m is not above "
            f"simulation.contact_gap = {gap:g} m: the tip starts in contact (x_t,z is the height above "
            f"z_b = {z_b:.3g} m)")
    _check_ranges(values, [("initial", "x_t")])
    _check_ranges(values, [("amplifier", k) for k in ("u_max", "bandwidth", "slew_rate")])


def needed_sections(values: dict[str, Any]) -> list[tuple[str, str, str]]:
    """The optional sections a model's scenarios use, as (who needs it, section, why):
    ``who`` is ``scenarios.<name>`` or ``firmware.dlqr_weights``, ``section`` e.g.
    ``observer.cascaded``, ``why`` empty or the setting that names the section. A scenario
    needs its controller's section; the PD baseline also the section its
    ``controller.pd.weights`` names; an output-feedback scenario its observer's section.
    ``firmware.law = "dlqr"`` needs the section ``firmware.dlqr_weights`` names. (The
    state-feedback scenario named by ``output_feedback.saturation_source`` is a scenario
    of the file, so its own needs are in the list.)"""
    out = []
    pd = values["controller"].get("pd")
    for n, entry in values["scenarios"].items():
        who = f"scenarios.{n}"
        out.append((who, f"controller.{entry['controller']}", ""))
        if entry["controller"] == "pd" and pd is not None:
            out.append((who, f"controller.{pd['weights']}", f'controller.pd.weights = "{pd["weights"]}"'))
        if entry["observer"] is not None:
            out.append((who, f"observer.{entry['observer']}", ""))
    fw = values["firmware"]
    if fw["law"] == "dlqr":
        out.append(("firmware.dlqr_weights", f"controller.{fw['dlqr_weights']}", 'firmware.law = "dlqr"'))
    return out


def check_sections(values: dict[str, Any]) -> None:
    """InputError, one line naming both, for the first needed section that is missing,
    e.g. ``scenarios.cascaded-ehgo: needs [observer.cascaded], which is missing``."""
    for who, section, why in needed_sections(values):
        group, sub = section.split(".")
        if sub not in values.get(group, {}):
            because = f" ({why})" if why else ""
            raise InputError(f"{who}: needs [{section}]{because}, which is missing")


def load_model(path: str | Path | None = None) -> ModelFile:
    """Read and validate a model file (default: ``models/thesis.toml``)."""
    p = Path(path) if path is not None else DEFAULT_MODEL
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p.name}: cannot read model file ({exc.strerror})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{p.name}: not a UTF-8 text file") from None
    return parse_model(text, name=p.name)


def with_changes(model: ModelFile, changes: dict[tuple[str, ...], Any], label: str) -> ModelFile:
    """A variant of a validated model with some values replaced, e.g.
    ``{("plant", "epsilon"): 0.05}``; each new value is validated against the schema.
    The variant's hash (which keys the build cache) covers the base file and the changes."""
    values = model.parameters()
    for path, value in changes.items():
        where = ".".join(path)
        node, schema = values, {**_SCHEMA, **_OPTIONAL}
        for i, part in enumerate(path[:-1]):
            if not isinstance(schema, dict) or not isinstance(schema.get(part), dict):
                raise InputError(f"{where}: unknown key")
            if part not in node:
                raise InputError(f"{where}: [{'.'.join(path[:i + 1])}] is missing from {model.name}")
            node, schema = node[part], schema[part]
        key = schema.get(path[-1]) if isinstance(schema, dict) else None
        if not isinstance(key, Key):
            raise InputError(f"{where}: unknown key")
        if value is None and key.optional:
            node[path[-1]] = key.default  # None: leave the optional key out
            continue
        node[path[-1]] = _check_value(where, key, list(value) if isinstance(value, tuple) else value)
    _check_consistency(values)
    digest = hashlib.sha256((model.sha256 + repr(sorted(changes.items()))).encode()).hexdigest()
    return typed(f"{model.name} [{label}]", digest, values)


def schema_key(path: tuple[str, ...]) -> Key | None:
    """The schema entry of the model-file key ``path`` (e.g. ``("plant", "A_H")``), or
    None when no such key exists (parameter studies check the keys they will change)."""
    node: Any = {**_SCHEMA, **_OPTIONAL}
    for part in path:
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node if isinstance(node, Key) else None
