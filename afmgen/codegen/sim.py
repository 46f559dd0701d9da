"""The simulation target: CasADi kernels, the C loop, its API header, a standalone main,
a Makefile and the ctypes wrapper of one scenario.

Every number the templates print comes from the scenario's description JSON
(``design.json``); the CasADi Functions of the description are printed by CasADi's own
code generator.
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import casadi as cs
import numpy as np

from afmgen.codegen import lanes
from afmgen.codegen.render import banner, c_frac, c_literal, c_name, environment, observer_state_doc, state_rows, status_rows
from afmgen.design.description import Description
from afmgen import abi
from afmgen.design.stability import axis_blocks
from afmgen.modelfile import facts
from afmgen.modelfile.tableaux import DOPRI54, IMEX_DELTA, IMEX_GAMMA

TEMPLATES = [
    ("sim.h.j2", "{p}_sim.h"),
    ("sim.c.j2", "{p}_sim.c"),
    ("main.c.j2", "main_{p}.c"),
    ("wrapper.py.j2", "{p}_wrapper.py"),
    ("Makefile.j2", "Makefile"),
]


# A function definition of CasADi's C with its opening brace ending the line (not indented,
# not a preprocessor line), and a declaration among the first lines of a body.
_C_DEFINITION = re.compile(r"^(?![\s#])[^;{}()]*\b\w+\(([^()]*)\)\s*\{$")
_C_DECLARATION = re.compile(r"^  (?:const )?(?:casadi_real|casadi_int|int|double)\b[^()=]*;$")
VOIDED_NOTE = "/* afmgen: (void) lines mark parameters that a function does not use (codegen.void_unused_parameters). */\n"


def void_unused_parameters(src: str) -> str:
    """CasADi's C keeps the full signature of every entry point whether its body uses the
    parameters or not (iw, w, mem of the kernels; mem of *_release), which
    -Wall -Wextra reports as unused parameters; CodeGenerator (casadi 3.8.2) has no option
    against it. After the leading declarations of each function body this inserts one
    line ``(void)name;`` per parameter that the body does not mention. Only whole
    function definitions of the form CasADi writes are touched (signature line ending in
    ``{``, body closed by ``}`` in column 0); nothing that is computed changes."""
    lines = src.split("\n")
    out, i = [], 0
    while i < len(lines):
        m = _C_DEFINITION.match(lines[i])
        out.append(lines[i])
        i += 1
        if not m:
            continue
        end = i
        while end < len(lines) and lines[end] != "}":
            end += 1
        body = lines[i:end]
        params = [re.findall(r"\w+", q)[-1] for q in m.group(1).split(",") if q.strip() not in ("", "void")]
        unused = [n for n in params if not any(re.search(rf"\b{n}\b", line) for line in body)]
        k = 0
        while k < len(body) and _C_DECLARATION.match(body[k]):
            k += 1
        out += body[:k] + (["  " + " ".join(f"(void){n};" for n in unused)] if unused else []) + body[k:]
        i = end
    return "\n".join(out)


def kernel_sources(fns: dict[str, cs.Function], p: str) -> dict[str, str]:
    """``<p>_kernels.c/.h``: the CasADi Functions printed by CasADi (work-vector ABI),
    with the parameters a function does not use marked ``(void)`` (warning-free C)."""
    cg = cs.CodeGenerator(f"{p}_kernels", {"with_header": True})
    for f in fns.values():
        cg.add(f)
    with tempfile.TemporaryDirectory() as tmp:
        cg.generate(tmp + "/")
        out = {name: (Path(tmp) / name).read_text() for name in (f"{p}_kernels.c", f"{p}_kernels.h")}
    out[f"{p}_kernels.c"] = VOIDED_NOTE + void_unused_parameters(out[f"{p}_kernels.c"])
    return out


# What each plant component is, for the standalone main's --help.
_PLANT_DOC = {"x_t": "tip position", "v_t": "tip velocity", "x_p": "piezotube position", "v_p": "piezotube velocity"}
_UNIT_TOKEN = {"m/s": "m_per_s", "m/s^2": "m_per_s2"}  # units in CSV column names (identifier characters only)


def csv_columns(j: dict) -> list[dict]:
    """The standalone main's CSV columns, in order: ``name`` (the header's, ending in its
    unit, e.g. ``x_t_x_m``, ``v_t_z_m_per_s``), ``group`` (the columns of one quantity,
    joined by commas) with its ``unit`` and ``doc`` (for --help), from the facts
    (PLANT_STATES, observer_unit) and the description's observer states."""
    def token(unit):
        return _UNIT_TOKEN.get(unit, unit)

    groups = [("t", "s", "time", False)]
    groups += [(n, u, _PLANT_DOC[n] + (" (z: height above the force equilibrium z_b)" if n == "x_t" else ""), True)
               for n, u in facts.PLANT_STATES]
    groups += [(n, facts.observer_unit(n), f"{j['observer']} observer's estimate {n}", True) for n in j["observer_states"]]
    if j["n_a"]:
        groups.append(("u_a", "V", "amplifier output voltage (the piezotube's input)", True))
    if j.get("n_s"):
        groups.append(("zeta", "m", "force loop's integrator (the z reference before its proportional part)", False))
    groups += [("u", "V", "piezotube voltages", True), ("f_ts", "N", "tip-sample force (2.4), positive = repulsive", False)]
    out = []
    for name, unit, doc, per_axis in groups:
        names = [f"{name}_{a}_{token(unit)}" for a in "xyz"] if per_axis else [f"{name}_{token(unit)}"]
        out.append(dict(names=names, group=",".join(names), unit=unit, doc=doc))
    return out


def integrator_rows() -> list[dict]:
    """facts.INTEGRATORS for the templates: every id, and the explicit tableaux with
    their coefficients as C literals (zeros left out)."""
    rows = []
    for m in facts.INTEGRATORS:
        row = dict(name=m.name, id=m.id, order=m.order, comment=m.comment, explicit=m.explicit, adaptive=m.adaptive)
        if m.explicit:
            tab = m.tableau
            row.update(
                stages=len(tab.c),
                c=[c_frac(c) for c in tab.c],
                a=[[(k, c_frac(a)) for k, a in enumerate(r) if a != 0] for r in tab.a],
                b=[(k, c_frac(b)) for k, b in enumerate(tab.b) if b != 0],
            )
        rows.append(row)
    return rows


def embedded_rows() -> dict:
    """The adaptive Dormand-Prince pair (afmgen.modelfile.tableaux.DOPRI54) as C expressions."""
    dp = DOPRI54
    return dict(stages=len(dp.c), c=[c_frac(v) for v in dp.c], a=[[c_frac(v) for v in row] for row in dp.a],
                e=[c_frac(v) for v in dp.e], d=[c_frac(v) for v in dp.d])


def _p_context(j: dict) -> dict:
    """The default run-time parameter vectors (raster and zero reference, no law bound, the
    amplifier's range) as C and Python literals."""
    ras = j["parameters"]["reference"]["raster"]
    u_amp = [float(v) for v in j["parameters"]["amplifier"]["u_max"]]  # "inf" in the JSON for an unbounded amplifier
    ref_raster = [ras["amplitude_x"], ras["line_period"], ras["line_step_y"]]
    ref_zero = [0.0, ras["line_period"], 0.0]
    settle = j["parameters"]["scan"]["settle"] if j.get("scan") else None
    values = {k: abi.p_vector(r, np.inf, u_amp, settle).tolist() for k, r in (("raster", ref_raster), ("zero", ref_zero))}

    def c_or_inf(x: float) -> str:
        return "HUGE_VAL" if x == np.inf else c_literal(x)

    def py_or_inf(x: float) -> str:
        return "np.inf" if x == np.inf else c_literal(x)

    return dict(p_raster=[c_literal(v) for v in ref_raster], p_raster_c=[c_or_inf(v) for v in values["raster"]],
                p_zero_c=[c_or_inf(v) for v in values["zero"]], p_raster_py=[py_or_inf(v) for v in values["raster"]],
                p_zero_py=[py_or_inf(v) for v in values["zero"]])


def _linear_context(j: dict) -> dict:
    """The loop's linear forms for the IMEX and exponential methods, as C literals."""
    lin, n_w = j["linearisation"], j["n_w"]
    L = np.array(lin["L"])
    return dict(
        D=[c_literal(x) for x in lin["imex_scaling"]],
        Ls=[c_literal(x) for row in lin["L_scaled"] for x in row],
        L_rows=[[(k, c_literal(c)) for k, c in enumerate(row) if c != 0] for row in lin["L"]],
        J_rows=[[(k, c_literal(c)) for k, c in enumerate(row) if c != 0] for row in lin["J"]],
        # the block solve covers the indices a + 3 k of the three axes: every state must be one
        # (a force loop's zeta is not, so that loop takes the full solve)
        axis_decoupled=len(axis_blocks(L)) == 3 and n_w % 3 == 0,
        # the same for the exponential method's tables (functions of J)
        j_decoupled=len(axis_blocks(np.array(lin["J"]), L)) == 3 and n_w % 3 == 0,
    )


def _amplifier_context(j: dict) -> dict:
    """The amplifier's states and constants (docs/amplifier.md)."""
    amp = j["parameters"]["amplifier"]
    slew = amp["slew_rate"] is not None
    return dict(
        n_a=j["n_a"], amp_index=j["n_w"] - j["n_a"], slew=slew,
        amp_omega=[c_literal(2 * np.pi * f) for f in amp["bandwidth"]] if amp["bandwidth"] else [],
        amp_slew=[c_literal(v) for v in amp["slew_rate"]] if slew else [],
        amp_bandwidth_text=", ".join(f"{f:g}" for f in amp["bandwidth"]) if amp["bandwidth"] else "",
        amp_slew_text=", ".join(f"{v:g}" for v in amp["slew_rate"]) if slew else "",
    )


def _kernel_sizes(fns: dict[str, cs.Function]) -> dict:
    """Each kernel's work-vector sizes, and the largest of each over the kernels."""
    sizes = {k: dict(arg=f.sz_arg(), res=f.sz_res(), iw=f.sz_iw(), w=f.sz_w()) for k, f in fns.items()}
    return dict(sizes=sizes, **{f"max_{k}": max(s[k] for s in sizes.values()) for k in ("w", "iw", "arg", "res")})


def _method_context() -> dict:
    """The integrators, the status codes and the layouts of peaks[] (facts and tableaux)."""
    return dict(integrators=integrator_rows(), dopri54=embedded_rows(), imex_gamma=c_literal(IMEX_GAMMA),
                imex_delta=c_literal(IMEX_DELTA), sim_status=status_rows(facts.SimStatus),
                sim_code={s.name: int(s) for s in facts.SimStatus},
                peak_index={k: abi.PEAKS.offset(k.lower()) for k in ("E1", "U", "F_TS")}, n_peaks=abi.PEAKS.size)


def context(j: dict, fns: dict[str, cs.Function]) -> dict:
    """The sim templates' context, from the description JSON ``j`` and the kernels' sizes."""
    p = c_name(j["scenario"])
    opts = j["options"]
    n_w = j["n_w"]
    scan = bool(j.get("scan"))
    return dict(
        p=p, P=p.upper(), scenario=j["scenario"], controller=j["controller"], banner=banner(j), py_banner=banner(j, "py"),
        n_x=j["n_x"], n_w=n_w, n_o=n_w - j["n_x"], n_u=j["n_u"], n_p=abi.p_layout(scan).size,
        **abi.template_context(p, scan),
        observer=j["observer"], obs_states=observer_state_doc(j["observer_states"]), **state_rows(),
        **_linear_context(j), **_kernel_sizes(fns), **_method_context(), **_p_context(j), **_amplifier_context(j),
        z_b=c_literal(j["z_b"]), x0=[c_literal(a) for a in j["x0"]],
        dt=c_literal(opts["dt"]), t_end=c_literal(opts["t_end"]), record_every=opts["record_every"],
        # the standalone main steps at a fixed dt: the default integrator, or for an adaptive
        # default its fixed-step counterpart (facts.Integrator.fixed)
        default_integrator=j["fixed_integrator"],
        scan=j.get("scan"), n_surface=len(j.get("surface", [])),
        contact_gap=c_literal(opts["contact_gap"]), state_bound=c_literal(opts["state_bound"]),
        limits=[c_literal(v) for v in abi.LIMITS.vector(contact_gap=opts["contact_gap"], state_bound=opts["state_bound"])],
        csv_columns=csv_columns(j), csv_header=",".join(n for c in csv_columns(j) for n in c["names"]),
    )


def sources(desc: Description) -> dict[str, str]:
    """The simulation target's files of one scenario as ``{file name: text}`` (from the
    description's loop part: the firmware is not needed)."""
    j = desc.loop_json()
    fns = desc.loop.functions
    p = c_name(j["scenario"])
    files = {k: banner(j) + v for k, v in kernel_sources(fns, p).items()}
    ctx = context({**j, "fixed_integrator": desc.scenario.fixed_integrator}, fns)
    env = environment()
    for tpl, out in TEMPLATES:
        files[out.format(p=p)] = env.get_template(tpl).render(**ctx)
    files.update(lanes.sources(ctx, fns, files[f"{p}_kernels.c"]))
    return files
