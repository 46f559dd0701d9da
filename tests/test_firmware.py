"""Firmware controller library (generated/<s>/<p>_ctrl*.c): strict compiles, symbols,
float range, Cortex-M4 build and qemu run, closed loops, sampled-loop stability.

The cross toolchain and qemu come from Debian's packages (`make fw-tools`, run by `make
test` and `make firmware`); a missing tool fails its test with that reason.
"""

import ctypes
import re
import subprocess

import numpy as np
import pytest
import scipy.linalg as sla

from afmgen.codegen.render import c_literal
from afmgen.design import describe
from afmgen.design import firmware as fw
from afmgen.design.laws import fts_slope
from afmgen.tools import fwcheck as fc
from afmgen.modelfile.schema import with_changes
from afmgen.errors import InputError
from afmgen.run.numpy_loop import rk4
from afmgen.run.runtime import simulate
from afmgen.design.stability import eigenvalues
from afmgen.modelfile.facts import CtrlStatus
from conftest import SCENARIOS, STATE_FEEDBACK

STABLE_IN_FLOAT = [s for s in SCENARIOS if s != "cascaded-ehgo"]  # the cascade's float loop is not (test below)
E0 = 3e-9  # m, Table 3.2 initial tip error on every axis


def _need(name):
    try:
        return fc.tool(name)
    except fc.ToolMissing as exc:
        pytest.fail(str(exc))


@pytest.fixture(scope="module")
def loops(model, tmp_path_factory):
    """Host closed loop of every scenario (double plant, double and float controllers)."""
    _need("gcc")
    out = tmp_path_factory.mktemp("fw-loops")
    res = {}
    for sc in SCENARIOS:
        n, rec = fc.horizon(model, sc)
        u_max = fc.u_bound(model, sc)
        res[sc] = dict(fc.closed_loop(fc.lib(sc), out, n, u_max, rec, n_dump=200), u_max=u_max, out=out)
    return res


@pytest.mark.parametrize("cc", ["gcc", "clang"])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_strict_compile_no_libc_no_globals(scenario, cc, tmp_path):
    """-std=c99 -Wall -Wextra -Wpedantic -Werror -Wdouble-promotion -Wfloat-conversion,
    both precisions; the objects call nothing beyond <math.h>, hold no writable data and
    export exactly <q>_init and <q>_step."""
    _need(cc)
    lb = fc.lib(scenario)
    for prec, suffix in fc.PRECISIONS.items():
        obj = fc.compile_object(cc, lb, prec, tmp_path)
        syms = fc.symbols(obj)
        assert fc.undefined(obj) <= fc.MATH, (prec, fc.undefined(obj))
        assert not [n for t, n in syms if t in "BbDdCGgSs"], syms
        q = lb.p + suffix
        assert sorted(n for t, n in syms if t == "T") == [f"{q}_init", f"{q}_step"]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_float_source_is_single_precision(scenario):
    """Every floating literal of the float build is f-suffixed; no double type or call."""
    text = fc.lib(scenario).source("float").read_text()
    code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    lits = re.findall(r"(?<![\w.])(\d+\.\d*(?:e[+-]?\d+)?|\d+e[+-]?\d+)(f?)", code)
    assert lits and all(f == "f" for _, f in lits), [l for l in lits if not l[1]][:5]
    assert "double" not in code


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_constants_well_inside_float_range(model, scenario):
    """In the internal units (nm, us, nN) every constant of the float build lies in
    [1e-30, 1e30]; the force constants are the closed forms of (2.4) in those units."""
    code = re.sub(r"/\*.*?\*/", "", fc.lib(scenario).source("float").read_text(), flags=re.S)
    vals = [abs(float(v)) for v in re.findall(r"(?<![\w.])(\d+\.\d*(?:e[+-]?\d+)?)f", code)]
    nz = [v for v in vals if v != 0]
    assert 1e-30 <= min(nz) and max(nz) <= 1e30, (min(nz), max(nz))
    it = describe(model, scenario).firmware.internal
    p = model.plant
    assert it.c8 == pytest.approx(p.R_H * p.r_t / 180 * 1e81, rel=1e-12)  # nN nm^8: 113.3
    assert it.c8 == pytest.approx(113.3, rel=1e-3)
    assert it.c2 == pytest.approx(p.A_H * p.r_t / 6 * 1e27, rel=1e-12)  # nN nm^2: 4.6625
    assert it.z_b == pytest.approx(1.7019, rel=1e-4)  # nm
    with pytest.raises(InputError, match="outside the normal range of float"):
        c_literal(p.R_H * p.r_t / 180, "float")  # the same constant in SI: 1.1e-79


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_cortex_m4_build(scenario, tmp_path):
    """arm-none-eabi-gcc -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -O2: no static
    memory; the float object needs no helper at all (every operation on the FPU), the
    double one only libgcc's soft-float routines (the M4's FPU is single precision)."""
    _need("arm-none-eabi-gcc")
    m4 = fc.cortex_m4(fc.lib(scenario), tmp_path)
    for prec, r in m4.items():
        assert r["text"] > 0 and r["data"] == 0 and r["bss"] == 0, (prec, r)
    assert m4["float"]["undefined"] == []
    assert m4["double"]["undefined"] and all(re.fullmatch(r"__aeabi_[dl]\w+", n) for n in m4["double"]["undefined"])
    assert m4["float"]["text"] < m4["double"]["text"]
    print(f"{scenario}: Cortex-M4 .text/.data/.bss double {m4['double']['text']}/0/0, float {m4['float']['text']}/0/0")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_qemu_cortex_m4_matches_host(scenario, loops, tmp_path):
    """200 samples of the host closed loop through both precisions on the emulated
    Cortex-M4 (qemu mps2-an386, semihosting): u and status bit for bit as on the host.
    The instruction count per step (qemu -icount) is calibrated against a loop of known
    length: exactly 40 instructions per SysTick tick (1 ns each, 25 MHz)."""
    _need("arm-none-eabi-gcc")
    _need("qemu-system-arm")
    lb = fc.lib(scenario)
    hdr = tmp_path / "vectors.h"
    assert fc.vectors_header(loops[scenario]["dump"], loops[scenario]["u_max"], hdr) == 200
    host = fc.vectors_host(lb, hdr, tmp_path)
    arm, timing = fc.vectors_qemu(lb, hdr, tmp_path)
    assert len(host) == 200 and arm == host
    assert timing["insn_per_tick"] == 40.0
    assert 100 < timing["float"] < timing["double"] < 1e5
    v = fc.parse_vectors(host)
    rel = np.max(np.abs(v["u_f"] - v["u_d"])) / np.max(np.abs(v["u_d"]))
    assert np.all(np.isfinite(v["u_d"])) and rel <= 1e-2  # the cascade's float drift needs longer than 200 samples
    print(f"{scenario}: {timing['double']:.0f} / {timing['float']:.0f} instructions per step (double / float), "
          f"max|u_f - u_d|/max|u| = {rel:.3g}")


@pytest.mark.parametrize("scenario", STABLE_IN_FLOAT)
def test_float_controller_tracks_double(scenario, loops):
    """Fed the double plant, the float32 controller's tip trajectory stays within 1 % of
    the initial error of the double controller's, over 200 us at Ts = 1e-9 s."""
    r = loops[scenario]
    assert np.all(r["dev"] <= 0.01 * E0), r["dev"] / E0
    assert r["status_f"][CtrlStatus.NONFINITE_INPUT] == 0 and r["status_f"][CtrlStatus.OUT_OF_RANGE] == 0
    assert np.all(np.abs(r["x_t_end"]) < 0.05 * E0)  # and the loop converges


def test_cascade_float_fails_as_the_analysis_predicts(model, loops):
    """cascaded-ehgo: the sampled loop is stable in double only below Ts = 2.7e-13 s, and
    with its coefficients rounded to float it is unstable at every Ts (spectral radius
    > 1), so the float controller leaves the double one: the 1 % of e_0 bound the others meet fails
    (docs/firmware.md)."""
    Ts = model.scenarios["cascaded-ehgo"].Ts
    assert fw.spectral_radius(describe(model, "cascaded-ehgo"), Ts) < 1 < fw.spectral_radius(describe(model, "cascaded-ehgo"), Ts, np.float32)
    assert np.max(loops["cascaded-ehgo"]["dev"]) > 0.01 * E0


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_double_firmware_matches_continuous_simulation(model, scenario, loops):
    """Second method: the sampled double loop (ZOH u, discretised observer) and the
    continuous-time closed loop of `afmgen simulate` agree within 0.5 % of the initial
    tip error at every recorded sample."""
    r = loops[scenario]
    Ts = r["t"][1] - r["t"][0]
    dt = model.scenarios[scenario].options.dt
    c = simulate(model, scenario, t_end=r["t"][-1], dt=dt, record_every=int(round(Ts / dt)))
    k = min(len(c.t), len(r["t"]))
    assert k >= 10 and np.allclose(c.t[:k], r["t"][:k], rtol=0, atol=1e-15)
    assert np.max(np.abs(c.x_t[:k] - r["x_t_d"][:k])) <= 5e-3 * E0


def _scipy_radius(model, scenario, Ts):
    """Spectral radius of the sampled state-feedback loop with scipy's expm and numpy's
    eigvals on the whole 12-state loop (no axis split, double precision)."""
    A, B = fw.plant_linear(describe(model, scenario))
    fm = describe(model, scenario).firmware.maps
    K = fm.K_y.copy()
    K[:, 2] += fm.k_F * fts_slope(describe(model, scenario).tip)
    E = sla.expm(np.block([[A, B], [np.zeros((3, 15))]]) * Ts)
    return max(abs(np.linalg.eigvals(E[:12, :12] + E[:12, 12:] @ K)))


@pytest.mark.parametrize("scenario", STATE_FEEDBACK)
def test_sampled_loop_radius_second_method(model, scenario):
    """The 50-digit per-axis radius agrees with scipy/numpy on the full loop, and for a
    short Ts it is exp(Ts * spectral abscissa of the continuous loop) (closed form)."""
    for Ts in (1e-9, 5e-9, 2e-8, 1e-7, 1e-6):
        assert fw.spectral_radius(describe(model, scenario), Ts) == pytest.approx(_scipy_radius(model, scenario, Ts), rel=1e-9)
    alpha = max(ev.real.max() for ev in eigenvalues(describe(model, scenario).loop.J))
    assert fw.spectral_radius(describe(model, scenario), 1e-11) == pytest.approx(np.exp(1e-11 * alpha), abs=1e-12)


def test_observer_discretisation_second_method(model):
    """Phi, G_u, G_0, G_1 of the combined observer over Ts = 1e-9 s (poles at -3e10 1/s)
    equal a fine RK4 integration of (5.8) with u held and y linear in time."""
    fm = describe(model, "combined-hgo").firmware.maps
    Ts = 1e-9
    d = fw.discretise(fm, Ts)
    io, iy = fw.axis_index(15, 2), fw.axis_index(6, 2)
    A, Bu, By = fm.A_o[np.ix_(io, io)], fm.B_u[io, 2], fm.B_y[np.ix_(io, iy)]

    def run(x, u, y0, dy, n=4000):
        return rk4(lambda t, x: A @ x + Bu * u + By @ (y0 + dy * t / Ts), x, 0.0, Ts / n, n)

    x0 = np.array([1e-9, 1e-3, 5e3, 1.1e-9, 2e-3])  # m, m/s, m/s^2, m, m/s
    y0, dy, u = np.array([2e-9, 1.5e-9]), np.array([1e-11, -2e-11]), 0.3
    want = run(x0, u, y0, dy)
    got = d.Phi[np.ix_(io, io)] @ x0 + d.G_u[io, 2] * u + d.G_0[np.ix_(io, iy)] @ y0 + d.G_1[np.ix_(io, iy)] @ dy
    assert np.allclose(got, want, rtol=1e-8, atol=0), (got, want)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_largest_stable_sample_period(model, scenario):
    """The reported bound separates stable from unstable sample periods, and is far
    below the 1e-6 s (1 MHz) of a real AFM controller for every thesis scenario."""
    h = fw.largest_stable_Ts(describe(model, scenario), Ts_min=1e-14)
    assert 0 < h < 1e-7
    assert fw.spectral_radius(describe(model, scenario), 0.97 * h) < 1 < fw.spectral_radius(describe(model, scenario), 1.05 * h)
    assert fw.spectral_radius(describe(model, scenario), 1e-6) > 1


def test_sample_period_bound_in_time_domain(model, tmp_path):
    """The nonlinear loop generated at 0.8x its largest stable Ts converges on the
    nonlinear plant; generated at 1.3x it diverges (no saturation: the tip error grows
    beyond 3 nm)."""
    h = fw.largest_stable_Ts(describe(model, "nonlinear"))
    assert h == pytest.approx(2.355e-8, rel=2e-2)
    out = {}
    for f in (0.8, 1.3):
        var = with_changes(model, {("firmware", "Ts"): f * h}, f"Ts x{f}")
        d = fc.variant_tree(var, "nonlinear", tmp_path / f"x{f}").folder
        n = int(round(2e-5 / (f * h)))
        out[f] = fc.closed_loop(fc.lib("nonlinear", d), d, n, [1e30] * 3, n, substeps=20)
    assert np.all(np.abs(out[0.8]["x_t_end"]) < E0)
    assert not np.all(np.abs(out[1.3]["x_t_end"]) < E0)


def _shared(scenario, tmp_path, prec="double"):
    lb = fc.lib(scenario)
    so = tmp_path / f"{lb.p}_{prec}.so"
    subprocess.run([_need("gcc"), "-O2", "-std=c99", "-shared", "-fPIC", "-o", str(so), str(lb.source(prec))], check=True)
    return ctypes.CDLL(str(so)), lb.p + fc.PRECISIONS[prec]


@pytest.mark.parametrize("prec", ["double", "float"])
@pytest.mark.parametrize("scenario", ["nonlinear", "combined-hgo"])
def test_status_codes(scenario, prec, tmp_path):
    """OK at the equilibrium; NaN input: status 2 and the previous u held; a 20 nm error:
    clipped to the default 10 V (status 1); the tip at the surface: status 3."""
    so, q = _shared(scenario, tmp_path, prec)
    real = ctypes.c_double if prec == "double" else ctypes.c_float
    n_y = 12 if scenario == "nonlinear" else 6
    ctx = ctypes.create_string_buffer(4096)
    step = getattr(so, f"{q}_step")
    step.restype = ctypes.c_int
    getattr(so, f"{q}_init")(ctx, None)
    y, ref, u = (real * n_y)(), (real * 6)(), (real * 3)()
    assert step(ctx, y, ref, u) == CtrlStatus.OK and max(map(abs, u)) < 1e-6  # V: f_ts(0) rounded
    y[0] = 20e-9 if scenario == "nonlinear" else 0.0
    if scenario != "nonlinear":
        for _ in range(50):  # let the observer see the offset
            status = step(ctx, y, ref, u)
        y[0] = 20e-9
        for _ in range(50):
            status = step(ctx, y, ref, u)
    else:
        status = step(ctx, y, ref, u)
    assert status == CtrlStatus.SATURATED and abs(u[0]) == pytest.approx(10.0)
    held = list(u)
    y[1] = float("nan")
    assert step(ctx, y, ref, u) == CtrlStatus.NONFINITE_INPUT and list(u) == held
    y[1] = 0.0
    y[2] = -1.6e-9  # m: the gap z_b + x_tz = 0.1 nm is below contact_gap
    for _ in range(1 if scenario == "nonlinear" else 50):
        status = step(ctx, y, ref, u)
    assert status == CtrlStatus.OUT_OF_RANGE


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_header_documents_the_interface(model, scenario):
    lb = fc.lib(scenario)
    for prec, suffix in fc.PRECISIONS.items():
        h = (lb.folder / f"{lb.p}_ctrl{suffix}.h").read_text()
        q = (lb.p + suffix).upper()
        Ts = float(re.search(rf"#define {q}_CTRL_TS (\S+?)f? ", h).group(1))
        assert Ts == pytest.approx(model.scenarios[scenario].Ts, rel=1e-7)
        for s in ("ref[6]: x_1*(3) m, x_2*(3) m/s", "u[3]:   V", "nm, us, nN, V", f"{q}_CTRL_CTX_REALS", f"{q}_CTRL_STACK_REALS",
                  f"{q}_CTRL_Y_INDEX", f"typedef {prec} {lb.p}{suffix}_real;"):
            assert s in h, (prec, s)


def test_bare_metal_example_runs_in_qemu(tmp_path):
    """examples/firmware: the float controller linked into a bare-metal main, run on the
    emulated Cortex-M4; the program checks the status codes itself and exits 0."""
    _need("arm-none-eabi-gcc")
    _need("qemu-system-arm")
    elf = tmp_path / "example.elf"
    r = subprocess.run(["make", "-s", "-C", str(fc.EXAMPLE_DIR), "run", f"ELF={elf}"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    text = r.stdout + r.stderr  # qemu writes semihosting output to stderr
    assert "non-finite sample held" in text and "steps saturated: " in text


def test_bad_sample_period_is_one_line_error(model):
    with pytest.raises(InputError, match=r"^firmware.Ts: must be a finite number > 0 \[s\], got -1e-06$"):
        with_changes(model, {("firmware", "Ts"): -1e-6}, "bad")


@pytest.fixture(scope="module")
def mhz(model, tmp_path_factory):
    return {r["scenario"]: r for r in fc.one_megahertz(model, tmp_path_factory.mktemp("fw-1mhz"))}


@pytest.mark.parametrize("scenario", fc.MHZ_SCENARIOS)
def test_one_megahertz_option(model, scenario, mhz):
    """law = "dlqr" with eps_h_scale = 1000 at Ts = 1e-6 s: the sampled loop is stable in
    both precisions; on the nonlinear plant the tip error falls below 1e-3 of e_0 within
    2 ms and the float controller tracks the double one within 1 % of e_0."""
    r = mhz[scenario]
    assert r["radius_1us"] < 0.99 and r["radius_1us_float"] < 0.99
    assert r["error"][2e-3]["1MHz"] < 1e-3
    assert max(r["tip_dev_pct"]) < 1.0
    print(scenario, r["error"])


def test_one_megahertz_thesis_law_is_unstable(model):
    """With the thesis' own laws no scenario is stable at 1 MHz (the reason for the option)."""
    var = with_changes(model, {("firmware", "Ts"): 1e-6}, "1 MHz thesis law")
    for sc in fc.MHZ_SCENARIOS:
        assert fw.spectral_radius(describe(var, sc), 1e-6) > 1.5, sc
