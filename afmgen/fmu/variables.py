"""The model variables of a scenario's FMU, per kind, as data for the templates.

A :class:`Variable` is one FMI 2.0 ScalarVariable: name, type (Real or Integer), causality,
variability, initial, start value, SI unit and description. Value references are the
position in the instance's array of its type (``r[]`` for Real, ``iv[]`` for Integer,
Integer references offset by the number of Reals so that every reference is unique).
Variables come in groups (``y``, ``ref``, ``u``, ``x``, ...): the C template addresses a
group by its first slot.

Kinds (docs/fmu.md):
  * ``controller``: the firmware controller library ``<p>_ctrl.c`` (or ``_f32``);
  * ``plant``: the plant (2.2) with the tip force (2.4), kernel ``<p>_plant``, RK4;
  * ``closed-loop``: the scenario's simulation loop ``<p>_simulate``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from afmgen import abi
from afmgen.design.description import Description
from afmgen.modelfile import facts

KINDS = ("controller", "plant", "closed-loop")
AXES = "xyz"

# SI units and their base-unit exponents (kg, m, s, A) for UnitDefinitions.
UNITS = {
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "s": {"s": 1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "J.m6": {"kg": 1, "m": 8, "s": -2},
}
_UNIT_NAME = {"m/s^2": "m/s2"}  # facts' spelling -> the UnitDefinitions name

_PLANT_DOC = {"x_t": "tip position", "v_t": "tip velocity", "x_p": "piezotube position", "v_p": "piezotube velocity"}


@dataclass(frozen=True)
class Variable:
    name: str
    type: str  # "Real" or "Integer"
    causality: str  # input, output, parameter, local
    variability: str  # continuous, discrete, fixed, tunable, constant
    initial: str | None  # exact, calculated, or None (not given: inputs)
    start: float | int | None
    unit: str | None
    description: str
    group: str
    vr: int = -1
    min: int | None = None  # Integer only: the allowed range, in modelDescription.xml
    max: int | None = None


def _unit(u: str) -> str:
    return _UNIT_NAME.get(u, u)


def _plant_names() -> list[tuple[str, str, str]]:
    """(name, unit, description) of the 12 plant states, component-major like x."""
    out = []
    for comp, unit in facts.PLANT_STATES:
        for a in AXES:
            extra = " (height above the force equilibrium z_b)" if comp == "x_t" and a == "z" else ""
            out.append((f"{comp}_{a}", unit, f"{_PLANT_DOC[comp]}, {a} axis{extra}"))
    return out


def _amp_names(desc: Description) -> list[tuple[str, str, str]]:
    """(name, unit, description) of the amplifier's output states (none without a bandwidth)."""
    if not desc.loop.n_a:
        return []
    return [(f"u_a_{a}", "V", f"amplifier output voltage (the piezotube's input), {a} axis") for a in AXES]


def _amp_range(desc: Description, group: str) -> list[Variable]:
    return [_real(f"u_amp_{a}", "parameter", "fixed", "exact", desc.model.amplifier.u_max[i], "V",
                  f"amplifier output range +-u_amp, {a} axis: the command is clipped to it (INF: unbounded)", group)
            for i, a in enumerate(AXES)]


def _real(name, causality, variability, initial, start, unit, doc, group) -> Variable:
    return Variable(name, "Real", causality, variability, initial, None if start is None else float(start),
                    _unit(unit), doc, group)


def _outputs_x(desc: Description, group: str = "x") -> list[Variable]:
    return [_real(n, "output", "continuous", "calculated", None, u, d, group) for n, u, d in _plant_names()]


def _x0_parameters(desc: Description, n: int, observer: bool = True) -> list[Variable]:
    names = [n_ for n_, _, _ in _plant_names()]
    units = [u for _, u, _ in _plant_names()]
    docs = [f"initial {d}" for _, _, d in _plant_names()]
    j = desc.loop_json()
    for s in j["observer_states"] if observer else []:
        for a in AXES:
            names.append(f"{s}_{a}")
            units.append(facts.observer_unit(s))
            docs.append(f"initial {j['observer']} observer estimate {s}, {a} axis")
    for name, unit, doc in _amp_names(desc):
        names.append(name)
        units.append(unit)
        docs.append(f"initial {doc}")
    x0 = list(desc.x0[: facts.N_X]) + (list(desc.x0[facts.N_X : j["n_w"] - desc.loop.n_a]) if observer else []) + \
        [0.0] * desc.loop.n_a
    return [_real(f"{names[k]}_0", "parameter", "fixed", "exact", x0[k], units[k], docs[k] + " (Table 3.2)", "x0")
            for k in range(n)]


def _constants(desc: Description) -> list[Variable]:
    """The tip-force constants, compiled into the kernels as numbers: shown, not settable."""
    pl = desc.model.plant
    note = "; compiled into the generated kernel, not settable"
    return [
        _real("z_b", "local", "constant", "exact", desc.z_b, "m", "force equilibrium of (2.4), origin of the tip height" + note,
              "const"),
        _real("A_H", "local", "constant", "exact", pl.A_H, "J", "attractive Hamaker constant" + note, "const"),
        _real("R_H", "local", "constant", "exact", pl.R_H, "J.m6", "repulsive Hamaker constant" + note, "const"),
    ]


def _limits(desc: Description) -> list[Variable]:
    o = desc.scenario.options
    return [
        _real("contact_gap", "parameter", "fixed", "exact", o.contact_gap, "m",
              "jump-to-contact limit: a tip-sample gap z_b + x_t_z at or below it stops the run (fmi2Error)", "contact_gap"),
        _real("state_bound", "parameter", "fixed", "exact", o.state_bound, "m",
              "divergence limit on |x_t| and |x_p| per axis (fmi2Error beyond it)", "state_bound"),
    ]


def controller_variables(desc: Description, float32: bool) -> list[Variable]:
    fw = desc.json()["firmware"]
    plant = _plant_names()
    out = [_real(f"y_{plant[i][0]}", "input", "continuous", None, 0.0, plant[i][1], f"measurement: {plant[i][2]}", "y")
           for i in fw["y_index"]]
    for k, (comp, unit) in enumerate((("x1_ref", "m"), ("x2_ref", "m/s"))):
        what = "reference tip position x_1*" if k == 0 else "reference tip velocity x_2*"
        out += [_real(f"{comp}_{a}", "input", "continuous", None, 0.0, unit, f"{what}, {a} axis", "ref") for a in AXES]
    out += [_real(f"u_max_{a}", "parameter", "tunable", "exact", desc.model.firmware.u_max[i], "V",
                  f"saturation bound of u, {a} axis (> 0)", "u_max") for i, a in enumerate(AXES)]
    out += [_real(f"u_{a}", "output", "discrete", "calculated", None, "V",
                  f"piezotube voltage, {a} axis: the controller's output, held over the step", "u") for a in AXES]
    codes = ", ".join(f"{int(s)} {s.name}" for s in facts.CtrlStatus)
    out.append(Variable("status", "Integer", "output", "discrete", "calculated", None, None,
                        f"status code of the last controller step: {codes}", "status"))
    return out


def plant_variables(desc: Description) -> list[Variable]:
    out = [_real(f"u_{a}", "input", "continuous", None, 0.0, "V",
                 f"commanded piezotube voltage, {a} axis (held over the step; the amplifier applies it)", "u")
           for a in AXES]
    out += _outputs_x(desc)
    out += [_real(n, "output", "continuous", "calculated", None, u, d, "x") for n, u, d in _amp_names(desc)]
    out.append(_real("f_ts", "output", "continuous", "calculated", None, "N",
                     "tip-sample force (2.4) on the z axis, positive = repulsive", "f_ts"))
    out += _amp_range(desc, "u_amp")
    out += _x0_parameters(desc, facts.N_X + desc.loop.n_a, observer=False)
    out.append(_real("dt", "parameter", "fixed", "exact", desc.scenario.options.dt, "s",
                     "RK4 step; a communication step must be a whole number of dt", "dt"))
    out += _limits(desc)
    out += _constants(desc)
    return out


def _p_parameters(desc: Description, j: dict) -> list[Variable]:
    """Group "p": the loop's run-time parameters, one variable per entry of afmgen.abi.P in its
    order (a per-axis slot as <name>_x, _y, _z), so that the FMU's array is <p>_sim.h's p."""
    ras = desc.model.raster
    sat = "saturation bound of the output-feedback law" if j["observer"] else "unused by state feedback"
    start = {"amplitude_x": ras.amplitude_x, "line_period": ras.line_period, "line_step_y": ras.line_step_y,
             "u_max": desc.model.firmware.u_max, "u_amp": desc.model.amplifier.u_max}
    doc = {"amplitude_x": "raster reference: fast-axis triangle amplitude (0 with line_step_y 0: the zero reference)",
           "line_period": "raster reference: period of one line", "line_step_y": "raster reference: slow-axis step per line",
           "u_max": sat + ", {a} axis", "u_amp": "amplifier output range +-u_amp, {a} axis: the command is clipped to it (INF: unbounded)"}
    out = []
    for slot in abi.P.slots:
        if slot.size == 1:
            out.append(_real(slot.name, "parameter", "fixed", "exact", start[slot.name], slot.unit, doc[slot.name], "p"))
        else:
            out += [_real(f"{slot.name}_{a}", "parameter", "fixed", "exact", start[slot.name][i], slot.unit,
                          doc[slot.name].format(a=a), "p") for i, a in enumerate(AXES)]
    return out


def closed_loop_variables(desc: Description) -> list[Variable]:
    j = desc.loop_json()
    out = _outputs_x(desc)
    for s in j["observer_states"]:
        unit = facts.observer_unit(s)
        out += [_real(f"{s}_{a}", "output", "continuous", "calculated", None, unit,
                      f"{j['observer']} observer estimate {s}, {a} axis", "x") for a in AXES]
    out += [_real(n, "output", "continuous", "calculated", None, u, d, "x") for n, u, d in _amp_names(desc)]
    out += [_real(f"u_{a}", "output", "continuous", "calculated", None, "V",
                  f"the controller's command, {a} axis (the amplifier applies it to the piezotube)", "u") for a in AXES]
    out.append(_real("f_ts", "output", "continuous", "calculated", None, "N",
                     "tip-sample force (2.4) on the z axis, positive = repulsive", "f_ts"))
    out += _p_parameters(desc, j)
    out += _x0_parameters(desc, j["n_w"])
    out.append(_real("dt", "parameter", "fixed", "exact", desc.scenario.options.dt, "s",
                     "integrator step; a communication step must be a whole number of dt", "dt"))
    default = desc.scenario.fixed_integrator
    out.append(Variable("integrator", "Integer", "parameter", "fixed", "exact", facts.INTEGRATOR_ID[default], None,
                        f"fixed-step method: {fixed_step_names()} (default {default}, the scenario's fixed-step "
                        "method; the adaptive methods of afmgen simulate are not available here)", "integrator",
                        min=0, max=len(facts.FIXED_STEP) - 1))
    out += _limits(desc)
    out += _constants(desc)
    return out


def fixed_step_names() -> str:
    """The closed loop's integrator values, "0 euler, 1 heun, ...": the fixed-step methods
    (ids 0 .. len(FIXED_STEP) - 1). A communication step runs whole steps of dt; the
    adaptive methods choose their own steps, from tables the FMU does not hold."""
    fixed = [m for m in facts.INTEGRATORS if not m.adaptive]
    assert [m.id for m in fixed] == list(range(len(fixed)))  # the FMU checks 0 <= integrator < len(fixed)
    return ", ".join(f"{m.id} {m.name}" for m in fixed)


def variables(desc: Description, kind: str, float32: bool = False) -> list[Variable]:
    """The FMU's variables, value references assigned (Reals first, then Integers)."""
    vs = {"controller": lambda: controller_variables(desc, float32), "plant": lambda: plant_variables(desc),
          "closed-loop": lambda: closed_loop_variables(desc)}[kind]()
    reals = [v for v in vs if v.type == "Real"]
    ints = [v for v in vs if v.type == "Integer"]
    vr = {id(v): k for k, v in enumerate(reals)}
    vr.update({id(v): len(reals) + k for k, v in enumerate(ints)})
    return [replace(v, vr=vr[id(v)]) for v in vs]


def offsets(vs: list[Variable]) -> dict[str, int]:
    """The first slot of each group in its type's array (Integer slots from 0)."""
    n_real = sum(v.type == "Real" for v in vs)
    out: dict[str, int] = {}
    for v in vs:
        slot = v.vr if v.type == "Real" else v.vr - n_real
        out.setdefault(v.group, slot)
    return out
