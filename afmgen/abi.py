"""What the generated C and the Python side agree on, written once.

The C libraries of a scenario (the simulation loop ``<p>_sim``, the ensemble loop
``<p>_ensemble``, the firmware-in-the-loop driver ``<q>_sampled``) and their Python
callers exchange vectors with a fixed layout and call functions that take a few structs.
Every layout, every struct and every exported function is a record here:

* :class:`Layout`: a vector of named slots (the run-time parameter vector ``p``, the
  adaptive loop's state ``ctl``, the ``peaks[]``, ``saturated[]``, ``counts[]`` and
  ``limits[]`` vectors). Its :meth:`Layout.vector` is the only builder of such a vector;
  the templates print its offsets as ``<P>_SIM_<VECTOR>_<SLOT>`` macros.
* :class:`Struct`: a C struct (members with C types, SI units in their comments); the
  headers print it as a ``typedef struct``, and :func:`structure` gives the ctypes
  ``Structure`` with the same members, so both sides follow one table.
* :class:`Function`: an exported C function (return type and typed arguments); the
  headers print its prototype and :func:`bind` sets ctypes' ``argtypes`` from it.

The status codes and integrator ids are ``afmgen.modelfile.facts``'; ``design.json`` carries
:func:`describe_abi` so that a firmware or FMU user can read the layouts.

Members marked ``scan`` exist only in an imaging loop's build (the sample's grid).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Any

import numpy as np

from afmgen.cache import memo


@dataclass(frozen=True)
class Slot:
    """One named slot of a vector: ``size`` entries in ``unit``; ``default``: the value a
    builder that does not name the slot gets (None: it must be named)."""

    name: str
    size: int = 1
    unit: str = "1"
    doc: str = ""
    default: float | None = None


class Layout:
    """A vector of named slots, in order."""

    def __init__(self, name: str, slots: list[Slot], doc: str = "", macro: str = "", count: str = ""):
        # macro: the C macros' stem (<P>_SIM_<macro>_<SLOT>), count: the size's (<P>_SIM_<count>)
        self.name, self.slots, self.doc = name, tuple(slots), doc
        self.macro, self.count = macro or name.upper(), count or f"N{name.upper()}"
        offsets, k = {}, 0
        for s in self.slots:
            offsets[s.name] = k
            k += s.size
        self._offsets, self.size = offsets, k

    def offset(self, name: str) -> int:
        return self._offsets[name]

    def slice(self, name: str) -> slice:
        k = self._offsets[name]
        return slice(k, k + self.slot(name).size)

    def slot(self, name: str) -> Slot:
        return next(s for s in self.slots if s.name == name)

    def vector(self, **values) -> np.ndarray:
        """The vector with every slot given by name (a number, or ``size`` numbers)."""
        missing = [s.name for s in self.slots if s.name not in values and s.default is None]
        extra = sorted(set(values) - set(self._offsets))
        if missing or extra:
            raise ValueError(f"{self.name}: needs {', '.join(missing) or 'nothing more'}; unknown {', '.join(extra) or 'none'}")
        out = np.empty(self.size)
        for s in self.slots:
            out[self.slice(s.name)] = np.broadcast_to(np.asarray(values.get(s.name, s.default), dtype=float), (s.size,))
        return out

    def rows(self) -> list[dict[str, Any]]:
        """The slots for the templates: NAME (upper case), offset, size, unit, doc."""
        return [{"name": s.name.upper(), "macro": f"{self.macro}_{s.name.upper()}", "offset": self._offsets[s.name],
                 "size": s.size, "unit": s.unit, "doc": s.doc} for s in self.slots]

    def json(self) -> dict[str, Any]:
        return {"size": self.size, "slots": [{"name": s.name, "offset": self._offsets[s.name], "size": s.size,
                                              "unit": s.unit, "doc": s.doc} for s in self.slots]}


# ---- vectors ------------------------------------------------------------------------------

_LAW = Slot("u_max", 3, "V", "the output-feedback law's bound per axis (HUGE_VAL: none; state feedback ignores it)")
_AMP = Slot("u_amp", 3, "V", "the amplifier's output range per axis (HUGE_VAL: unbounded)")

# The run-time parameters of a closed loop: the raster reference and the two bounds.
P = Layout("p", [
    Slot("amplitude_x", 1, "m", "raster amplitude in x (0: the zero reference)"),
    Slot("line_period", 1, "s", "raster line period"),
    Slot("line_step_y", 1, "m", "raster line step in y (0: the zero reference)"),
    _LAW, _AMP,
], "run-time parameters of the closed loop", macro="P", count="NP")

# The run-time parameters of an imaging loop (afmgen.physics.model.scan_reference).
P_SCAN = Layout("p", [
    Slot("half_x", 1, "m", "the frame's half-size in x"),
    Slot("line_period", 1, "s", "line period of the frame"),
    Slot("line_step_y", 1, "m", "line step in y"),
    _LAW, _AMP,
    Slot("settle", 1, "s", "settling time before the frame"),
], "run-time parameters of the imaging loop", macro="P", count="NP")


def p_layout(scan: bool) -> Layout:
    return P_SCAN if scan else P


def reference(p) -> np.ndarray:
    """The three reference numbers of a p vector (amplitude_x, line_period, line_step_y; for an
    imaging loop the frame's half-size, line period, line step): P_SCAN keeps them, and the
    bounds, at P's offsets."""
    return np.asarray(p, dtype=float)[[P.offset("amplitude_x"), P.offset("line_period"), P.offset("line_step_y")]]


def p_vector(reference, u_max, u_amp, settle: float | None = None) -> np.ndarray:
    """The run-time parameter vector (the only place one is assembled): ``reference`` the
    three reference numbers (raster amplitude_x m, line_period s, line_step_y m; for an
    imaging loop the frame's half-size m, line period s, line step m), the law's bound and
    the amplifier's range (V, per axis), and for an imaging loop the settling time (s)."""
    a, T, dy = (float(v) for v in reference)
    if settle is None:
        return P.vector(amplitude_x=a, line_period=T, line_step_y=dy, u_max=u_max, u_amp=u_amp)
    return P_SCAN.vector(half_x=a, line_period=T, line_step_y=dy, u_max=u_max, u_amp=u_amp, settle=settle)


CTL = Layout("ctl", [
    Slot("t", 1, "s", "the time the run stands at"),
    Slot("h_next", 1, "s", "DOPRI54's next step (0: start at h_max)"),
    Slot("err_prev", 1, "1", "DOPRI54's previous error norm (0: none)"),
    Slot("etd_level", 1, "1", "ETD3's level"),
    Slot("span_last", 1, "s", "the span of the tables etd_last"),
    Slot("span", 1, "s", "the span of the tables etd"),
    Slot("intervals", 1, "1", "output intervals done since the run's start (0 for a fresh run)"),
    Slot("etd_top", 1, "1", "ETD3's smallest level, -up (the largest step H 2^up)"),
    Slot("auto_method", 1, "1", "auto: the method of the turn (0 ETD3, 1 DOPRI54; 0 for a fresh run)"),
    Slot("auto_mark", 1, "1", "auto: the interval index where ETD3's turn started or where DOPRI54 hands back"),
    Slot("auto_doublings", 1, "1", "auto: the wait's doubling count"),
], "the adaptive loop's state across calls (in/out)", macro="CTL", count="NCTL")

PEAKS = Layout("peaks", [
    Slot("e1", 3, "m", "max |e_1| = |x_t - x_1*(t)| per axis"),
    Slot("u", 3, "V", "max |u| per axis"),
    Slot("f_ts", 1, "N", "max |f_ts|"),
], "running maxima over the points of a run", macro="PEAK", count="NPEAKS")

SATURATED = Layout("saturated", [
    Slot("law", 3, "1", "points with the output-feedback law at its bound, |u_i| >= u_max_i"),
    Slot("amp", 3, "1", "points with the command beyond the amplifier's range, |u_i| > u_amp_i"),
    Slot("slew", 3, "1", "points with the amplifier's output at its slew-rate limit"),
], "counts of points per axis", macro="SAT", count="NSAT")

COUNTS = Layout("counts", [
    Slot("accepted", 1, "1", "accepted steps"),
    Slot("rejected", 1, "1", "rejected steps"),
    Slot("evaluations", 1, "1", "right-hand-side evaluations"),
], "the adaptive loop's work", macro="COUNT", count="NCOUNTS")

LIMITS = Layout("limits", [
    Slot("contact_gap", 1, "m", "the run stops when the tip-sample gap z_b + x_tz falls to it"),
    Slot("state_bound", 1, "m", "the run stops when |x_t| or |x_p| exceeds it"),
], "the run's stop conditions", macro="LIMIT", count="NLIMITS")


def sampled_counts(n_ctrl_status: int) -> Layout:
    """The counts of a firmware-in-the-loop run: the controller's status codes, then per axis
    the substeps whose held command is beyond the amplifier's range and those at its slew limit."""
    return Layout("counts", [Slot("ctrl", n_ctrl_status, "1", "the controller step's status codes 0 .. NSTATUS - 1"),
                             Slot("amp", 3, "1", "substeps with the held command beyond the amplifier's range"),
                             Slot("slew", 3, "1", "substeps at the amplifier's slew limit")],
                  "counts of a firmware-in-the-loop run", macro="COUNT", count="NCOUNTS")


# ---- structs and functions ----------------------------------------------------------------

@dataclass(frozen=True)
class Member:
    """A struct member or a function argument: C type, name, comment; ``scan``: only in an
    imaging loop's build."""

    ctype: str
    name: str
    doc: str = ""
    scan: bool = False


@dataclass(frozen=True)
class Struct:
    """``typedef struct { ... } <prefix>_<name>;``"""

    name: str
    members: tuple[Member, ...]
    doc: str = ""

    def fields(self, scan: bool) -> tuple[Member, ...]:
        return tuple(m for m in self.members if scan or not m.scan)


@dataclass(frozen=True)
class Function:
    """``<ret> <prefix><name>(<args>)``; an argument type ``{name}`` is the struct of that
    name (with the prefix)."""

    name: str
    ret: str
    args: tuple[Member, ...]
    doc: str = ""

    def arguments(self, scan: bool) -> tuple[Member, ...]:
        return tuple(a for a in self.args if scan or not a.scan)


_SURFACE = (
    Member("const double*", "surface", "the sample's grid [3][ny][nx]: h (m), A_H scale, R_H scale (1)", scan=True),
    Member("const long long*", "surface_n", "{nx, ny}, >= 2 each", scan=True),
    Member("const double*", "surface_geometry", "{x0, y0, dx, dy} (m) of grid point [0][0] and the spacings", scan=True),
)

PROBLEM = Struct("problem", (
    Member("const double*", "x0", "the start state w[NW] (SI)"),
    Member("const double*", "p", "run-time parameters p[NP] (the p vector)"),
    Member("const double*", "limits", "limits[NLIMITS]: contact gap (m), state bound (m)"),
    *_SURFACE,
), "what a run starts from")

FIXED = Struct("fixed", (
    Member("long long", "step0", "the start is t = step0 dt"),
    Member("double", "dt", "the step (s), finite and > 0"),
    Member("long long", "n_steps", "steps to take (>= 0)"),
    Member("int", "integrator", "a fixed-step integrator id"),
    Member("long long", "record_every", "a row every record_every steps (>= 1)"),
), "the options of a fixed-step run")

ADAPTIVE = Struct("adaptive", (
    Member("int", "integrator", "an adaptive integrator id"),
    Member("const double*", "t_out", "the output times (s), increasing"),
    Member("long long", "n_out", "their number"),
    Member("double", "t_stop", "the run's end (s), never stepped beyond"),
    Member("int", "resume", "1: go on from x0 = the previous call's x_final with its ctl"),
    Member("double", "rtol", "relative tolerance"),
    Member("const double*", "atol", "absolute tolerance per state, in the state's unit"),
    Member("double", "h_max", "DOPRI54's largest step (s)"),
    Member("long long", "max_steps", "trial steps (accepted + rejected) this call may take"),
    Member("const double*", "breaks", "times of the reference's corners (s), increasing; NULL when n_breaks is 0"),
    Member("long long", "n_breaks", "their number"),
    Member("const double*", "etd", "ETD3's tables (ETD3 and AUTO; NULL otherwise)"),
    Member("const double*", "etd_last", "the tables of a shorter last span (or NULL)"),
    Member("int", "n_levels", "levels of the tables, 0 .. n_levels"),
), "the options of an adaptive run")

ROWS = Struct("rows", (
    Member("double*", "rec_t", "rows' times (s), [max_rows]"),
    Member("double*", "rec_x", "rows' states, [max_rows][NW]"),
    Member("double*", "rec_u", "rows' commands (V), [max_rows][NU]"),
    Member("double*", "rec_f", "rows' f_ts (N), [max_rows]"),
    Member("long long", "max_rows", "room for rows (the arrays may be NULL when 0)"),
    Member("long long", "n_rows", "out: rows written"),
    Member("double*", "x_final", "out: the last state, [NW]"),
    Member("long long", "steps_done", "out: fixed-step runs: the steps taken"),
    Member("double*", "peaks", "out: peaks[NPEAKS] (NULL with saturated: no peaks)"),
    Member("long long*", "saturated", "out: saturated[NSAT]"),
    Member("long long*", "counts", "out: adaptive runs: counts[NCOUNTS]"),
), "where a run writes")

LANES = Struct("lanes", (
    Member("long long", "n_lanes", "trajectories (>= 1)"),
    Member("const double*", "x0", "start states [n_lanes][NW]"),
    Member("const double*", "p", "run-time parameters [n_lanes][NP]"),
    Member("const double*", "limits", "limits[NLIMITS], shared"),
    Member("int", "resume", "1: go on from the previous call's x_final"),
), "what an ensemble starts from")

LANE_ROWS = Struct("lane_rows", (
    Member("double*", "rec_t", "rows' times (s), [max_rows]"),
    Member("double*", "rec_x", "rows' states, [max_rows][n_lanes][NW]"),
    Member("double*", "rec_u", "rows' commands (V), [max_rows][n_lanes][NU]"),
    Member("double*", "rec_f", "rows' f_ts (N), [max_rows][n_lanes]"),
    Member("long long", "max_rows", "room for rows"),
    Member("long long", "n_rows", "out: rows written"),
    Member("double*", "x_final", "out: [n_lanes][NW]"),
    Member("long long*", "steps_done", "out: [n_lanes]"),
    Member("int*", "status", "in/out: [n_lanes]; a lane not OK on entry is left out"),
    Member("double*", "peaks", "out: [n_lanes][NPEAKS]"),
    Member("long long*", "saturated", "out: [n_lanes][NSAT]"),
), "where an ensemble writes")

SAMPLED_SETUP = Struct("sampled_setup", (
    Member("const double*", "xa0", "the plant's start state with the amplifier's, [NXA] (SI)"),
    Member("const double*", "p", "run-time parameters p[NP]"),
    Member("const double*", "limits", "limits[NLIMITS]"),
    Member("const double*", "u_max", "the controller's saturation bound (V), [3]"),
    Member("const double*", "noise_std", "measurement noise per channel (SI), [NY]; NULL: none"),
    Member("unsigned long long", "seed", "the noise's seed"),
    Member("int", "adc_bits", "0: no ADC, else 1 .. 30"),
    Member("const double*", "adc_range", "the ADC's range per channel (SI), [NY]"),
    Member("int", "delay", "the measurement's delay (samples, 0 .. MAX_DELAY)"),
    Member("long long", "substeps", "RK4 substeps of the plant per sample (>= 1)"),
), "the firmware-in-the-loop run's set-up")

SAMPLED_ROWS = Struct("sampled_rows", (
    Member("double*", "rec_t", "rows' times (s)"),
    Member("double*", "rec_x", "rows' states [NXA]"),
    Member("double*", "rec_u", "the command u_k, then the input held (V), [6]"),
    Member("double*", "rec_y", "the measurement y_k (SI), [NY]"),
    Member("double*", "rec_f", "f_ts at t_k (N)"),
    Member("int*", "rec_status", "the code the controller's step returned for u_k"),
    Member("long long", "max_rows", "room for rows"),
    Member("long long", "n_rows", "out: rows written"),
    Member("long long", "samples_done", "out: samples advanced"),
), "where the firmware-in-the-loop run writes")

SAMPLED_POINT = Struct("sampled_point", (
    Member("long long", "k", "the sample's index"),
    Member("double", "t", "its time t_k (s)"),
    Member("double*", "xa", "out: the state [NXA] (NULL: not wanted)"),
    Member("double*", "u", "out: the command and the held input [6]"),
    Member("double*", "y", "out: the measurement [NY]"),
    Member("double", "f", "f_ts (N)"),
    Member("int", "status", "the controller's last code"),
    Member("double*", "peaks", "out: the running peaks since the start [NPEAKS]"),
    Member("long long*", "counts", "out: the counts since the start [NCOUNTS]"),
), "the sample a firmware-in-the-loop run stands at")

STRUCTS = {s.name: s for s in (PROBLEM, FIXED, ADAPTIVE, ROWS, LANES, LANE_ROWS, SAMPLED_SETUP, SAMPLED_ROWS, SAMPLED_POINT)}

_EVAL = (Member("double", "t", "time (s)"), Member("const double*", "w", "the state [NW]"),
         Member("const double*", "p", "p[NP]"), Member("const double*", "s", "the surface under the tip", scan=True))

SIM_FUNCTIONS = (
    Function("_simulate", "int", (Member("const {problem}*", "in"), Member("const {fixed}*", "opt"),
                                  Member("{rows}*", "out")), "fixed steps"),
    Function("_simulate_adaptive", "int", (Member("const {problem}*", "in"), Member("const {adaptive}*", "opt"),
                                           Member("double*", "ctl", "ctl[NCTL], in/out"), Member("{rows}*", "out")),
             "error-controlled steps"),
    Function("_eval_rhs", "int", (*_EVAL, Member("double*", "wdot", "out: dw/dt [NW]"))),
    Function("_eval_control", "int", (*_EVAL, Member("double*", "u", "out: u [NU] (V)"))),
)
ENSEMBLE_FUNCTIONS = (
    Function("_simulate_many", "int", (Member("const {lanes}*", "in"), Member("const {fixed}*", "opt"),
                                       Member("{lane_rows}*", "out"), Member("double*", "work", "work memory"))),
)
SAMPLED_FUNCTIONS = (
    Function("_sampled_size", "size_t", ()),
    Function("_sampled_init", "int", (Member("void*", "run"), Member("const {sampled_setup}*", "setup"))),
    Function("_sampled_run", "int", (Member("void*", "run"), Member("long long", "n_samples"),
                                     Member("long long", "record_every"), Member("{sampled_rows}*", "out"))),
    Function("_sampled_state", "void", (Member("const void*", "run"), Member("{sampled_point}*", "out"))),
)
FUNCTIONS = {"sim": SIM_FUNCTIONS, "ensemble": ENSEMBLE_FUNCTIONS, "sampled": SAMPLED_FUNCTIONS}
MAX_ARGUMENTS = 8  # no exported entry point takes more


# ---- C text -------------------------------------------------------------------------------

def c_type(ctype: str, prefix: str) -> str:
    """A member's C type with the struct names prefixed ({rows} -> <prefix>_rows)."""
    return ctype.format(**{name: f"{prefix}_{name}" for name in STRUCTS})


def c_struct(s: Struct, prefix: str, scan: bool) -> str:
    """The ``typedef struct`` of ``s`` (members aligned, a comment each)."""
    lines = [f"/* {s.doc[:1].upper() + s.doc[1:]}. */", "typedef struct {"]
    for m in s.fields(scan):
        lines.append(f"  {c_type(m.ctype, prefix)} {m.name};{' /* ' + m.doc + ' */' if m.doc else ''}")
    lines.append(f"}} {prefix}_{s.name};")
    return "\n".join(lines)


def c_prototype(f: Function, prefix: str, scan: bool) -> str:
    args = ", ".join(f"{c_type(a.ctype, prefix)} {a.name}" for a in f.arguments(scan)) or "void"
    return f"{f.ret} {prefix}{f.name}({args})"


# ---- ctypes ------------------------------------------------------------------------------

# The C scalar types and their ctypes names (one table: the in-process binding takes the
# types, the generated wrapper prints the names; c_longlong is spelled as such, not as the
# c_long it aliases on LP64 platforms)
_PY_SCALARS = {"double": "ctypes.c_double", "int": "ctypes.c_int", "long long": "ctypes.c_longlong",
               "unsigned long long": "ctypes.c_ulonglong", "size_t": "ctypes.c_size_t"}
_SCALARS = {c: getattr(ctypes, name.split(".")[1]) for c, name in _PY_SCALARS.items()}
_STRUCTURES = memo("abi.structures")  # (struct, scan) -> its ctypes Structure (one class per layout)


def _ctypes_of(ctype: str, scan: bool):
    t = ctype.replace("const ", "").strip()
    if t in ("void*",):
        return ctypes.c_void_p
    if t.endswith("*"):
        base = t[:-1].strip()
        if base.startswith("{"):
            return ctypes.POINTER(structure(STRUCTS[base.strip("{}")], scan))
        return ctypes.POINTER(_SCALARS[base])
    if t == "void":
        return None
    return _SCALARS[t]


def structure(s: Struct, scan: bool) -> type:
    """The ctypes Structure with the members of ``s`` (C's layout, the same table)."""
    key = (s.name, scan)
    if key not in _STRUCTURES:
        fields = [(m.name, _ctypes_of(m.ctype, scan)) for m in s.fields(scan)]
        _STRUCTURES[key] = type(f"{s.name}{'_scan' if scan else ''}", (ctypes.Structure,), {"_fields_": fields})
    return _STRUCTURES[key]


def bind(lib, prefix: str, f: Function, scan: bool = False):
    """The ctypes function ``<prefix><name>`` of ``lib`` with its return and argument types
    from the record ``f``."""
    fn = getattr(lib, f"{prefix}{f.name}")
    fn.restype = _ctypes_of(f.ret, scan)
    fn.argtypes = [_ctypes_of(a.ctype, scan) for a in f.arguments(scan)]
    return fn


def bind_all(lib, prefix: str, target: str, scan: bool = False) -> dict[str, Any]:
    """Every function of a library kind ("sim", "ensemble", "sampled"), by name without the prefix."""
    return {f.name.lstrip("_"): bind(lib, prefix, f, scan) for f in FUNCTIONS[target]}


def fill(s: Struct, scan: bool, **values):
    """An instance of ``s``'s ctypes Structure with every member given by name: a missing
    member is refused, so that a forgotten pointer never defaults to NULL silently."""
    cls = structure(s, scan)
    names = [m.name for m in s.fields(scan)]
    missing = [n for n in names if n not in values]
    unknown = sorted(set(values) - set(names))
    if missing or unknown:
        raise ValueError(f"{s.name}: missing {', '.join(missing) or 'none'}; unknown {', '.join(unknown) or 'none'}")
    return cls(**values)


# ---- Python text (the generated wrapper needs numpy and ctypes only) ----------------------




def py_ctype(ctype: str) -> str:
    """The ctypes expression of a C type, as the generated wrapper spells it."""
    t = ctype.replace("const ", "").strip()
    if t == "void*":
        return "ctypes.c_void_p"
    if t.endswith("*"):
        base = t[:-1].strip()
        return f"ctypes.POINTER({base.strip('{}').title().replace('_', '')})" if base.startswith("{") else \
            f"ctypes.POINTER({_PY_SCALARS[base]})"
    return _PY_SCALARS[t]


def py_structure(s: Struct, scan: bool) -> str:
    """``class <Name>(ctypes.Structure)`` with the members of ``s``, for the wrapper."""
    name = s.name.title().replace("_", "")
    doc = s.doc[:1].upper() + s.doc[1:]
    lines = [f"class {name}(ctypes.Structure):", f'    """{doc} (the C struct {s.name})."""', "", "    _fields_ = ["]
    lines += [f'        ("{m.name}", {py_ctype(m.ctype)}),{"  # " + m.doc if m.doc else ""}' for m in s.fields(scan)]
    return "\n".join(lines + ["    ]"])


def py_argtypes(f: Function, scan: bool) -> str:
    return "[" + ", ".join(py_ctype(a.ctype) for a in f.arguments(scan)) + "]"


# ---- for the templates and design.json ----------------------------------------------------

def template_context(prefix: str, scan: bool) -> dict[str, Any]:
    """What the templates print of the ABI: the vectors' slots, the structs' typedefs and
    the functions' prototypes, for one build (prefix, imaging or not)."""
    layouts = {lay.name: lay for lay in (p_layout(scan), CTL, PEAKS, SATURATED, COUNTS, LIMITS)}
    return {
        "abi_layouts": {k: {"size": v.size, "count": v.count, "rows": v.rows(), "doc": v.doc} for k, v in layouts.items()},
        "abi_structs": {name: c_struct(s, prefix, scan) for name, s in STRUCTS.items()},
        "abi_prototypes": {f.name.lstrip("_"): c_prototype(f, prefix, scan) for fs in FUNCTIONS.values() for f in fs},
        "abi_py_structs": {name: py_structure(s, scan) for name, s in STRUCTS.items()},
        "abi_py_argtypes": {f.name.lstrip("_"): py_argtypes(f, scan) for fs in FUNCTIONS.values() for f in fs},
        "abi_py_restype": {f.name.lstrip("_"): ("None" if f.ret == "void" else py_ctype(f.ret)) for fs in FUNCTIONS.values()
                           for f in fs},
    }


def describe_abi(scan: bool) -> dict[str, Any]:
    """The layouts and the structs as JSON data (``design.json``'s ``abi``)."""
    return {
        "vectors": {lay.name: lay.json() for lay in (p_layout(scan), CTL, PEAKS, SATURATED, COUNTS, LIMITS)},
        "structs": {name: [{"type": m.ctype.strip("{}"), "name": m.name, "doc": m.doc} for m in s.fields(scan)]
                    for name, s in STRUCTS.items()},
    }
