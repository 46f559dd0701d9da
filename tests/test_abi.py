"""The C-Python ABI is one table (afmgen/abi.py): the headers, the generated wrapper and the
in-process bindings all follow it. Shown by moving every slot of the exchanged vectors
(padding slots inserted before them) and running the scenarios again in a fresh process:
the results are bit for bit those of the unchanged ABI, so no layout is written anywhere
else by hand."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afmgen import abi

ROOT = Path(__file__).resolve().parent.parent

_RUN = r"""
import hashlib, json, sys
import numpy as np
from afmgen import abi

if sys.argv[1] == "moved":
    pad = abi.Slot("spare", 2, "1", "padding of the test", default=0.0)
    def moved(lay, before):
        slots = list(lay.slots)
        k = [s.name for s in slots].index(before)
        return abi.Layout(lay.name, slots[:k] + [pad] + slots[k:], lay.doc, lay.macro, lay.count)
    abi.P = moved(abi.P, "u_max")
    abi.P_SCAN = moved(abi.P_SCAN, "u_max")
    abi.CTL = moved(abi.CTL, "t")
    abi.PEAKS = moved(abi.PEAKS, "e1")
    abi.SATURATED = moved(abi.SATURATED, "law")
    abi.COUNTS = moved(abi.COUNTS, "accepted")
    abi.LIMITS = moved(abi.LIMITS, "contact_gap")

from afmgen.codegen.sim import sources
from afmgen.design import describe
from afmgen.run.ensemble import simulate_many
from afmgen.run.runtime import simulate
from afmgen.modelfile.schema import load_model

m = load_model()
out = {"np": abi.P.size, "nctl": abi.CTL.size}
files = sources(describe(m, "nonlinear"))
out["header_np"] = int(__import__("re").search(r"#define NONLINEAR_SIM_NP (\d+)", files["nonlinear_sim.h"]).group(1))
out["wrapper_nctl"] = int(__import__("re").search(r"NCTL = .*?(\d+)  # ctl", files["nonlinear_wrapper.py"]).group(1))
for scenario, kw in (("nonlinear", dict(integrator="auto", rtol=1e-7)), ("combined-hgo", dict(integrator="rk4", dt=5e-11)),
                     ("pd", dict(integrator="rk4", dt=1e-9))):
    r = simulate(m, scenario, reference="raster", t_end=2e-5, **kw)
    h = hashlib.sha256()
    for a in (r.t, r.x, r.u, r.f_ts):
        h.update(np.ascontiguousarray(a).tobytes())
    out[scenario] = [h.hexdigest(), r.meta["peak_abs_e1"], r.meta["peak_abs_u"], r.meta.get("saturated_steps")]
e = simulate_many(m, "nonlinear", n=3, t_end=2e-6, dt=1e-9, params="raster")
out["ensemble"] = [e.x_final.tolist(), e.peak_abs_u.tolist(), e.amplifier_saturated_steps.tolist()]
print(json.dumps(out))
"""


def _run(which: str, cache: Path) -> dict:
    env = {**os.environ, "AFMGEN_CACHE_DIR": str(cache)}
    proc = subprocess.run([sys.executable, "-c", _RUN, which], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.splitlines()[-1])


def test_moving_every_slot_changes_no_result(tmp_path):
    """Padding before every slot of p, ctl, peaks[], saturated[], counts[] and limits[]: the
    header, the wrapper and the binding follow the table (sizes grow by 2), and the runs of
    three scenarios (adaptive, fixed-step with an observer's law bound, an ensemble) are
    bit for bit the same."""
    same, moved = _run("same", tmp_path / "a"), _run("moved", tmp_path / "b")
    assert moved["np"] == same["np"] + 2 == moved["header_np"]
    assert moved["nctl"] == same["nctl"] + 2 == moved["wrapper_nctl"]
    for key in ("nonlinear", "combined-hgo", "pd", "ensemble"):
        assert moved[key] == same[key], key


def test_exported_entry_points_take_few_arguments():
    """Every exported C function of every library takes at most 8 arguments."""
    for fs in abi.FUNCTIONS.values():
        for f in fs:
            for scan in (False, True):
                assert len(f.arguments(scan)) <= abi.MAX_ARGUMENTS, f.name


def test_the_ctypes_structures_are_the_c_structs(tmp_path):
    """The C structs of a generated header and the ctypes Structures from the same records have
    the same size and member offsets (compiled and asked with offsetof)."""
    from afmgen.codegen.sim import sources
    from afmgen.design import describe
    from afmgen.run.build import compiler
    from afmgen.modelfile.schema import load_model

    files = sources(describe(load_model(), "nonlinear"))
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    structs = ("problem", "fixed", "adaptive", "rows")
    lines = ['#include <stdio.h>', '#include <stddef.h>', '#include "nonlinear_sim.h"', "int main(void) {"]
    for s in structs:
        lines.append(f'  printf("{s} %zu\\n", sizeof(nonlinear_{s}));')
        for m in abi.STRUCTS[s].fields(False):
            lines.append(f'  printf("{s}.{m.name} %zu\\n", offsetof(nonlinear_{s}, {m.name}));')
    (tmp_path / "probe.c").write_text("\n".join(lines + ["  return 0;", "}"]) + "\n")
    exe = tmp_path / "probe"
    subprocess.run([compiler(), "-std=c99", "-I", str(tmp_path), str(tmp_path / "probe.c"), "-o", str(exe)], check=True)
    c = dict(line.rsplit(" ", 1) for line in subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.splitlines())
    for s in structs:
        cls = abi.structure(abi.STRUCTS[s], False)
        assert int(c[s]) == __import__("ctypes").sizeof(cls)
        for m in abi.STRUCTS[s].fields(False):
            assert int(c[f"{s}.{m.name}"]) == getattr(cls, m.name).offset, f"{s}.{m.name}"


def test_a_vector_names_every_slot():
    """Layout.vector is the only builder: every slot by name, nothing unknown."""
    v = abi.P.vector(amplitude_x=1.0, line_period=2.0, line_step_y=3.0, u_max=4.0, u_amp=[5.0, 6.0, 7.0])
    assert v.tolist() == [1, 2, 3, 4, 4, 4, 5, 6, 7]
    with pytest.raises(ValueError, match="p: needs u_amp"):
        abi.P.vector(amplitude_x=1.0, line_period=2.0, line_step_y=3.0, u_max=4.0)
    with pytest.raises(ValueError, match="unknown speed"):
        abi.P.vector(amplitude_x=1.0, line_period=2.0, line_step_y=3.0, u_max=4.0, u_amp=1.0, speed=3.0)
    assert [abi.P_SCAN.offset(n) for n in ("line_period", "u_max", "u_amp")] == [abi.P.offset(n) for n in ("line_period", "u_max", "u_amp")]


def test_design_json_carries_the_abi():
    """design.json has every vector's slots and every struct's members."""
    j = json.loads((ROOT / "generated" / "pd" / "design.json").read_text())["abi"]
    assert j["vectors"]["ctl"]["size"] == abi.CTL.size
    assert [s["name"] for s in j["vectors"]["p"]["slots"]] == [s.name for s in abi.P.slots]
    assert [m["name"] for m in j["structs"]["rows"]] == [m.name for m in abi.ROWS.members]
    assert np.all([re.fullmatch(r"[a-z_0-9]+", s) for s in j["structs"]])
