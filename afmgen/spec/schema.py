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
from afmgen.spec.facts import INTEGRATOR_NAMES
from afmgen.spec.types import ModelFile, typed

AXES = ("x", "y", "z")
INTEGRATORS = INTEGRATOR_NAMES  # afmgen.spec.facts.INTEGRATORS, in id order
CONTROLLERS = ("linear", "nonlinear", "pd")
OBSERVERS = ("combined", "cascaded")
COMPOSITE_FORMS = ("derived", "printed")
SCENARIO_KEYS = ("controller", "observer", "integrator", "dt", "Ts")  # Ts: firmware sample period [s]
# Sections whose subsections may each be omitted when no scenario needs them (check_sections).
SECTIONS_OF_CHOICE = ("observer", "controller")


@dataclass(frozen=True)
class Key:
    """Schema entry of one key: its kind, unit and admissible range."""

    kind: str  # "pos", "nonneg", "real", "unit_open", "gt1", "int_pos", "choice", "bool", "hurwitz", "name"
    unit: str = ""
    per_axis: bool = False
    choices: tuple[str, ...] = ()
    length: int = 0  # "hurwitz": number of coefficients
    note: str = ""  # appended to the constraint in error messages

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
    },
    "firmware": {  # the controller library generated/<scenario>/<s>_ctrl*.c (docs/firmware.md)
        "Ts": Key("pos", "s"),
        "u_max": Key("pos", "V", per_axis=True),
        "law": Key("choice", choices=("thesis", "dlqr")),
        "dlqr_weights": Key("choice", choices=("linear", "nonlinear")),
        "eps_h_scale": Key("pos", "1"),
    },
}

# Optional sections: absent means defaults (documented where they are used).
_OPTIONAL: dict[str, dict[str, Any]] = {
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
    if not math.isfinite(v):
        raise InputError(f"{where}: must be {key.describe()}{_unit(key)}, got {value!r}")
    ok = {
        "pos": v > 0,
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
        entries[name] = {"controller": ctrl, "observer": obs, **opts}
    return entries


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
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None
    digest = hashlib.sha256(text.encode()).hexdigest()
    return typed(name, digest, values)


def _check_consistency(values: dict[str, Any]) -> None:
    sim = values["simulation"]
    if sim["dt"] > sim["t_end"]:
        raise InputError(f"simulation.dt: must be <= simulation.t_end ({sim['t_end']} s), got {sim['dt']}")
    check_sections(values)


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
        node[path[-1]] = _check_value(where, key, list(value) if isinstance(value, tuple) else value)
    _check_consistency(values)
    digest = hashlib.sha256((model.sha256 + repr(sorted(changes.items()))).encode()).hexdigest()
    return typed(f"{model.name} [{label}]", digest, values)
