"""The simulation target: CasADi kernels, the C loop, its API header, a standalone main,
a Makefile and the ctypes wrapper of one scenario.

Every number the templates print comes from the scenario's description JSON
(``design.json``); the CasADi Functions of the description are printed by CasADi's own
code generator.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import casadi as cs
import numpy as np

from afmgen.codegen.render import banner, c_double, c_frac, c_name, environment, observer_state_doc
from afmgen.design.description import Description
from afmgen.design.stability import axis_blocks
from afmgen.spec.tableaux import INTEGRATORS

INTEGRATOR_IDS = {m.name: i for i, m in enumerate(INTEGRATORS)}
IMEX_ID = len(INTEGRATORS)  # IMEX ARS(2,2,2), written out in templates/sim.c.j2

TEMPLATES = [
    ("sim.h.j2", "{p}_sim.h"),
    ("sim.c.j2", "{p}_sim.c"),
    ("main.c.j2", "main_{p}.c"),
    ("wrapper.py.j2", "{p}_wrapper.py"),
    ("Makefile.j2", "Makefile"),
]


def kernel_sources(fns: dict[str, cs.Function], p: str) -> dict[str, str]:
    """``<p>_kernels.c/.h``: the CasADi Functions printed by CasADi (work-vector ABI)."""
    cg = cs.CodeGenerator(f"{p}_kernels", {"with_header": True})
    for f in fns.values():
        cg.add(f)
    with tempfile.TemporaryDirectory() as tmp:
        cg.generate(tmp + "/")
        return {name: (Path(tmp) / name).read_text() for name in (f"{p}_kernels.c", f"{p}_kernels.h")}


def context(j: dict, fns: dict[str, cs.Function]) -> dict:
    """The sim templates' context, from the description JSON ``j`` and the kernels' sizes."""
    p = c_name(j["scenario"])
    lin = j["linearisation"]
    L = np.array(lin["L"])
    opts = j["options"]
    ras = j["parameters"]["reference"]["raster"]
    sizes = {k: dict(arg=f.sz_arg(), res=f.sz_res(), iw=f.sz_iw(), w=f.sz_w()) for k, f in fns.items()}
    n_w = j["n_w"]
    return dict(
        p=p,
        P=p.upper(),
        scenario=j["scenario"],
        controller=j["controller"],
        banner=banner(j),
        py_banner=banner(j, "py"),
        n_x=j["n_x"],
        n_w=n_w,
        n_o=n_w - j["n_x"],
        n_u=j["n_u"],
        n_p=j["n_p"],
        observer=j["observer"],
        obs_states=observer_state_doc(j["observer_states"]),
        imex_id=IMEX_ID,
        D=[c_double(x) for x in lin["imex_scaling"]],
        Ls=[c_double(x) for row in lin["L_scaled"] for x in row],
        L_rows=[[(k, c_double(c)) for k, c in enumerate(row) if c != 0] for row in lin["L"]],
        axis_decoupled=len(axis_blocks(L)) == 3,
        sizes=sizes,
        max_w=max(s["w"] for s in sizes.values()),
        max_iw=max(s["iw"] for s in sizes.values()),
        max_arg=max(s["arg"] for s in sizes.values()),
        max_res=max(s["res"] for s in sizes.values()),
        integrators=[
            dict(
                name=m.name,
                id=i,
                order=m.order,
                stages=len(m.c),
                c=[c_frac(c) for c in m.c],
                a=[[(k, c_frac(a)) for k, a in enumerate(row) if a != 0] for row in m.a],
                b=[(k, c_frac(b)) for k, b in enumerate(m.b) if b != 0],
            )
            for i, m in enumerate(INTEGRATORS)
        ],
        z_b=c_double(j["z_b"]),
        x0=[c_double(a) for a in j["x0"]],
        dt=c_double(opts["dt"]),
        t_end=c_double(opts["t_end"]),
        record_every=opts["record_every"],
        default_integrator=INTEGRATOR_IDS.get(opts["integrator"], IMEX_ID),
        p_raster=[c_double(ras["amplitude_x"]), c_double(ras["line_period"]), c_double(ras["line_step_y"])],
        contact_gap=c_double(opts["contact_gap"]),
        state_bound=c_double(opts["state_bound"]),
    )


def sources(desc: Description) -> dict[str, str]:
    """The simulation target's files of one scenario as ``{file name: text}``."""
    j = desc.json()
    fns = desc.loop.functions
    p = c_name(j["scenario"])
    files = {k: banner(j) + v for k, v in kernel_sources(fns, p).items()}
    ctx = context(j, fns)
    env = environment()
    for tpl, out in TEMPLATES:
        files[out.format(p=p)] = env.get_template(tpl).render(**ctx)
    return files
