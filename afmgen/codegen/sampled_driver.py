"""The sampled-data target: ``<q>_sampled.c/.h`` for q = <p> (double) and <p>_f32 (float),
the driver that runs the firmware controller library of a scenario (``<p>_ctrl*.c``, the
files ``generate`` delivers) in the loop with the continuous plant behind the amplifier
(kernel ``<p>_plant_amp``). Built into the cache by ``afmgen.run.build`` for
``afmgen simulate --sampled``; not part of the generated tree."""

from __future__ import annotations

import math

from afmgen import abi
from afmgen.codegen.render import banner, c_literal, c_name, environment, state_rows
from afmgen.codegen.sim import integrator_rows
from afmgen.design.description import Description
from afmgen.modelfile import facts

MAX_DELAY = 64  # samples of computation delay the driver holds


def _layout(lay: abi.Layout) -> dict:
    return {"size": lay.size, "rows": lay.rows(), "doc": lay.doc}


def sources(desc: Description) -> dict[str, str]:
    """``{file name: text}`` of the sampled-data driver of one scenario, both precisions."""
    j = desc.json()
    fns = desc.loop.functions
    used = [fns[k] for k in ("plant_amp", "reference", "f_ts")]
    p = c_name(j["scenario"])
    amp = j["parameters"]["amplifier"]
    slew = amp["slew_rate"] is not None
    env = environment()
    files = {}
    for real, suffix in (("double", ""), ("float", "_f32")):
        q = p + suffix
        ctx = dict(
            banner=banner(j), scenario=j["scenario"], p=p, P=p.upper(), q=q, Q=q.upper(), real=real,
            ctrl_header=f"{p}_ctrl{suffix}.h", n_x=j["n_x"], n_a=j["n_a"], n_xa=j["n_x"] + j["n_a"],
            n_y=len(j["firmware"]["y_index"]), max_delay=MAX_DELAY, **abi.template_context(q, False),
            counts_layout=_layout(abi.sampled_counts(len(facts.CtrlStatus))),
            n_ctrl_status=len(facts.CtrlStatus), slew=slew, Ts_lit=c_literal(j["firmware"]["Ts"]),
            amp_omega=[c_literal(2 * math.pi * f) for f in amp["bandwidth"]] if slew else [],
            amp_slew=[c_literal(v) for v in amp["slew_rate"]] if slew else [],
            max_arg=max(f.sz_arg() for f in used), max_res=max(f.sz_res() for f in used),
            max_iw=max(f.sz_iw() for f in used), max_w=max(f.sz_w() for f in used),
            integrators=integrator_rows(),
            **state_rows(),
        )
        files[f"{q}_sampled.h"] = env.get_template("sampled.h.j2").render(**ctx)
        files[f"{q}_sampled.c"] = env.get_template("sampled.c.j2").render(**ctx)
    return files
