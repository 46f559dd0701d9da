"""FMI 2.0 Co-Simulation FMUs (afmgen.fmu, `afmgen fmu`): validation by FMPy, the closed
loop against `afmgen.simulate`, the controller and plant FMUs coupled by FMPy against the
continuous loop within the sampling bound of docs/fmu.md, a rebuild from sources/, a
sanitizer run of the C, and bad input.

Kinds and scenarios: every kind on `nonlinear` (state feedback) and `combined-hgo`
(output feedback); the closed-loop kind on all five scenarios for validation."""

import io
import os
import shutil
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from concurrent.futures import ThreadPoolExecutor

import casadi as cs
import numpy as np
import pytest
import scipy.linalg as sla
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy import calloc, free
from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
from fmpy.validation import validate_fmu

import afmgen
from afmgen import abi
from afmgen.run.firmware_loop import simulate_sampled
from afmgen import fmu as F
from afmgen.design.loop import plant_linear
from afmgen.modelfile.facts import ADAPTIVE, FIXED_STEP, INTEGRATOR_ID
from afmgen.run.runtime import reference_parameters, saturation_bound
from conftest import SCENARIOS, run_cli

HARNESS = os.path.join(os.path.dirname(__file__), "c", "fmu_harness.c")
PAIR = ("nonlinear", "combined-hgo")  # state feedback, output feedback
FMI2_FUNCTIONS = {
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate", "fmi2FreeInstance",
    "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset",
    "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean",
    "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize",
    "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate", "fmi2GetDirectionalDerivative", "fmi2SetRealInputDerivatives",
    "fmi2GetRealOutputDerivatives", "fmi2DoStep", "fmi2CancelStep", "fmi2GetStatus", "fmi2GetRealStatus",
    "fmi2GetIntegerStatus", "fmi2GetBooleanStatus", "fmi2GetStringStatus",
}


@pytest.fixture(scope="module")
def fmus(model, tmp_path_factory):
    """{(scenario, kind): path} for every kind on PAIR (and the float controller of
    nonlinear), and the closed loop of every scenario."""
    out = tmp_path_factory.mktemp("fmu")
    jobs = [(sc, k, False) for sc in PAIR for k in F.KINDS] + [("nonlinear", "controller", True)]
    jobs += [(sc, "closed-loop", False) for sc in SCENARIOS if sc not in PAIR]
    descs = {sc: afmgen.describe(model, sc) for sc in dict.fromkeys(j[0] for j in jobs)}
    with ThreadPoolExecutor(max_workers=2) as pool:  # the compiles run in parallel
        done = list(pool.map(lambda j: F.write(F.export(descs[j[0]], j[1], float32=j[2]), out), jobs))
    return {(sc, k + ("-f32" if f32 else "")): path for (sc, k, f32), path in zip(jobs, done)}


def _vr(path):
    md = read_model_description(str(path))
    return md, {v.name: v.valueReference for v in md.modelVariables}


class _Log:
    """FMI callbacks with a logger that keeps the messages."""

    def __init__(self):
        self.messages = []

        def log(env, name, status, category, message):
            self.messages.append((status, message.decode()))

        self._log = fmi2CallbackLoggerTYPE(log)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = self._log
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)


def _slave(path, name, start=None, log=None):
    md, vr = _vr(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    s.instantiate(callbacks=None if log is None else log.callbacks)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    for n, v in (start or {}).items():
        s.setReal([vr[n]], [v])
    s.exitInitializationMode()
    return s, vr, md


@pytest.mark.parametrize("key", [(sc, k) for sc in PAIR for k in F.KINDS] + [("nonlinear", "controller-f32")]
                         + [(sc, "closed-loop") for sc in SCENARIOS if sc not in PAIR])
def test_fmpy_validates(fmus, key):
    path = fmus[key]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True)
    assert md.fmiVersion == "2.0" and md.coSimulation.modelIdentifier == path.stem
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    assert f"binaries/linux64/{path.stem}.so" in names and "sources/fmi2Functions.c" in names
    assert {f"sources/{f}" for f in md.buildConfigurations[0].sourceFileSets[0].sourceFiles} <= names
    for v in md.modelVariables:  # every variable has a description, and every Real an SI unit
        assert v.description and (v.type != "Real" or v.unit in F.UNITS), v.name


def test_every_fmi2_function_is_exported_and_nothing_else(fmus, tmp_path):
    for key in [("nonlinear", k) for k in F.KINDS]:
        with zipfile.ZipFile(fmus[key]) as zf:
            so = tmp_path / f"{key[1]}.so"
            so.write_bytes(zf.read(f"binaries/linux64/{fmus[key].stem}.so"))
        out = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True, check=True).stdout
        names = {line.split()[-1] for line in out.splitlines() if " T " in line}
        assert names == FMI2_FUNCTIONS, key


def test_guid_follows_the_description(model, fmus):
    d = afmgen.describe(model, "nonlinear")
    variant = afmgen.describe(afmgen.with_changes(model, {("plant", "A_H"): 2.0e-19}, "stronger"), "nonlinear")
    g = {k: read_model_description(str(fmus[("nonlinear", k)])).guid for k in ("controller", "controller-f32", "plant")}
    assert len(set(g.values())) == 3 and g["plant"] == F.guid(d, "plant", False)
    assert F.guid(variant, "plant", False) != g["plant"]


@pytest.mark.parametrize("scenario,reference", [("nonlinear", "raster"), ("combined-hgo", "zero")])
def test_closed_loop_reproduces_simulate(model, fmus, scenario, reference):
    """Same dt, integrator, reference and saturation: the FMU's rows are those of
    afmgen.simulate (the same C loop, cut into communication steps)."""
    d = afmgen.describe(model, scenario)
    dt, every, n = d.scenario.options.dt, 500, 40
    res = afmgen.simulate(model, scenario, reference=reference, t_end=n * every * dt, record_every=every,
                          integrator=model.scenarios[scenario].fixed_integrator)  # the FMU steps at a fixed dt
    p = reference_parameters(model, reference, saturation_bound(model, reference) if d.observer else (10.0,) * 3)
    start = dict(zip(["amplitude_x", "line_period", "line_step_y", "u_max_x", "u_max_y", "u_max_z"], p))
    names = [f"{c}_{a}" for c in ("x_t", "v_t", "x_p", "v_p") for a in "xyz"] + ["u_x", "u_y", "u_z", "f_ts"]
    r = simulate_fmu(str(fmus[(scenario, "closed-loop")]), stop_time=n * every * dt, output_interval=every * dt,
                     start_values=start, output=names)
    want = np.hstack([res.x_t, res.v_t, res.x_p, res.v_p, res.u, res.f_ts[:, None]])
    got = np.array([r[nm] for nm in names]).T
    assert got.shape == want.shape == (n + 1, 16)
    np.testing.assert_allclose(r["time"], res.t, rtol=1e-12, atol=0)
    scale = np.max(np.abs(want), axis=0)
    assert np.max(np.abs(got - want) / scale) <= 1e-9


@pytest.mark.parametrize("integrator", FIXED_STEP)
def test_closed_loop_runs_every_integrator_it_offers(model, fmus, integrator):
    """Each value the closed loop's `integrator` parameter allows (its min..max in the XML)
    is a fixed-step method, and the FMU run with it gives afmgen.simulate's rows with the
    same method (zero reference, 40 rows of 500 steps from Table 3.2)."""
    path = fmus[("nonlinear", "closed-loop")]
    md, _ = _vr(path)
    var = next(v for v in md.modelVariables if v.name == "integrator")
    assert (int(var.min), int(var.max)) == (0, len(FIXED_STEP) - 1) and FIXED_STEP[int(var.start)] == "rk4"
    d = afmgen.describe(model, "nonlinear")
    dt, every, n = d.scenario.options.dt, 500, 40
    res = afmgen.simulate(model, "nonlinear", reference="zero", t_end=n * every * dt, record_every=every,
                          integrator=integrator, force=True)  # euler is beyond its stability bound at dt
    start = {"amplitude_x": 0.0, "line_step_y": 0.0, "integrator": FIXED_STEP.index(integrator)}
    names = [f"{c}_{a}" for c in ("x_t", "v_t", "x_p", "v_p") for a in "xyz"] + ["u_x", "u_y", "u_z"]
    r = simulate_fmu(str(path), stop_time=n * every * dt, output_interval=every * dt, start_values=start, output=names)
    want = np.hstack([res.x_t, res.v_t, res.x_p, res.v_p, res.u])
    got = np.array([r[nm] for nm in names]).T
    assert got.shape == want.shape == (n + 1, 15)
    assert np.max(np.abs(got - want) / np.max(np.abs(want), axis=0)) <= 1e-9


@pytest.mark.parametrize("integrator", ADAPTIVE)
def test_closed_loop_refuses_an_adaptive_integrator_with_a_message(fmus, integrator):
    """The adaptive methods of afmgen simulate are not offered: setting one is an fmi2Error
    at the end of initialisation, with a log line naming the values that work."""
    log = _Log()
    md, vr = _vr(fmus[("nonlinear", "closed-loop")])
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmus[("nonlinear", "closed-loop")])),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="cl")
    s.instantiate(callbacks=log.callbacks)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setInteger([vr["integrator"]], [INTEGRATOR_ID[integrator]])
    with pytest.raises(FMICallException):
        s.exitInitializationMode()
    want = f"integrator = {INTEGRATOR_ID[integrator]}: must be one of 0 euler, 1 heun, 2 rk4, 3 dopri5, 4 imex"
    assert any(st == 3 and m.startswith(want) for st, m in log.messages), log.messages  # 3: fmi2Error
    s.freeInstance()


def test_controller_fmu_is_the_firmware_law(model, fmus):
    """simulate_fmu runs the controller FMU: with the Table 3.2 state as its measurement, its
    first u is the continuous law (the CasADi kernel) at that state, and the float library's
    within float rounding."""
    d = afmgen.describe(model, "nonlinear")
    x0 = d.x0
    names = [f"y_{c}_{a}" for c in ("x_t", "v_t", "x_p", "v_p") for a in "xyz"]
    law = np.array(d.loop.functions["control"](0.0, x0, reference_parameters(model, "zero"))).ravel()
    for key, tol in ((("nonlinear", "controller"), 1e-12), (("nonlinear", "controller-f32"), 1e-5)):
        r = simulate_fmu(str(fmus[key]), stop_time=5 * d.scenario.Ts, start_values=dict(zip(names, x0)),
                         output=["u_x", "u_y", "u_z", "status"])
        u = np.array([r["u_x"][1], r["u_y"][1], r["u_z"][1]])
        assert np.max(np.abs(u - law)) <= tol * np.max(np.abs(law)), key
        assert list(r["status"][1:]) == [0] * 5


def test_plant_fmu_runs_and_reports_contact(model, fmus):
    """simulate_fmu runs the plant at u = 0 from Table 3.2; started 0.3 nm from the surface
    the tip jumps to contact: fmi2Error with the gap in the logged message."""
    r = simulate_fmu(str(fmus[("nonlinear", "plant")]), stop_time=2e-7, output_interval=1e-8, output=["x_t_x", "x_t_z", "f_ts"])
    assert len(r) == 21 and np.all(np.isfinite(r["x_t_z"])) and r["x_t_x"][0] == 3e-9
    log = _Log()
    z_b = afmgen.describe(model, "nonlinear").z_b
    s, _, _ = _slave(fmus[("nonlinear", "plant")], "contact", {"x_t_z_0": 0.3e-9 - z_b}, log)
    with pytest.raises(FMICallException):
        for k in range(1000):
            s.doStep(k * 1e-9, 1e-9)
    assert any(st == 3 and "jump to contact" in m and "contact_gap = 2e-10 m" in m for st, m in log.messages), log.messages
    s.freeInstance()


def test_bad_step_is_refused_with_a_message(fmus):
    log = _Log()
    s, _, _ = _slave(fmus[("nonlinear", "controller")], "ctl", None, log)
    with pytest.raises(FMICallException):
        s.doStep(0.0, 2e-9)
    assert any("refused" in m and "Ts = 1.0000000000000001e-09 s" in m for _, m in log.messages), log.messages
    s.freeInstance()
    log = _Log()
    s, _, _ = _slave(fmus[("nonlinear", "plant")], "pl", None, log)
    with pytest.raises(FMICallException):
        s.doStep(0.0, 1.5e-9)
    assert any("not a whole number of steps dt" in m for _, m in log.messages), log.messages
    s.freeInstance()


def test_reset_and_fmu_state_repeat_the_run(fmus):
    s, vr, _ = _slave(fmus[("combined-hgo", "closed-loop")], "cl")
    refs = [vr["x_t_z"], vr["xhat_1t_z"], vr["u_z"]]
    for k in range(10):
        s.doStep(k * 1e-9, 1e-9)
    state = s.getFMUstate()
    blob = s.serializeFMUstate(state)
    for k in range(10, 20):
        s.doStep(k * 1e-9, 1e-9)
    end = s.getReal(refs)
    s.setFMUstate(s.deSerializeFMUstate(blob))
    for k in range(10, 20):
        s.doStep(k * 1e-9, 1e-9)
    assert s.getReal(refs) == end
    s.reset()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    for k in range(20):
        s.doStep(k * 1e-9, 1e-9)
    assert s.getReal(refs) == end and end[0] != s.getReal([vr["x_t_z_0"]])[0]
    s.freeFMUstate(state)
    s.freeInstance()


def sampling_bound(desc, Ts, t, udot):
    """First-order bound on |x_sampled - x_continuous| at t_n = t[n] per plant state
    (docs/fmu.md): Ts^2 sum_i sum_{k<=n} |[exp(J (t_n - t_k)) B]_ji| |du_i/dt (t_k)|."""
    J, B = desc.loop.J, plant_linear(list(desc.axes), desc.tip)[1]
    Phi, g, gs = sla.expm(J * Ts), B.copy(), []
    for _ in range(len(t)):
        gs.append(np.abs(g))
        g = Phi @ g
    gs = np.array(gs)
    return np.array([[Ts * Ts * sum(np.convolve(gs[:, j, i], np.abs(udot[i]))[: len(t)] for i in range(3))]
                     for j in range(12)])[:, 0, :].T


def test_controller_and_plant_coupled_by_fmpy_track_the_continuous_loop(model, fmus):
    """Gauss-Seidel coupling at Ts = dt = 1e-9 s (controller first, then the plant with the
    new u held), 10 µs from Table 3.2: the tip stays within the sampling bound of the
    continuous run at every sample, and uses a good part of it (a one-sample delay in
    the coupling would break the bound)."""
    d = afmgen.describe(model, "nonlinear")
    Ts, N = float(d.scenario.Ts), 10000
    c, cv, cmd = _slave(fmus[("nonlinear", "controller")], "controller")
    p, pv, _ = _slave(fmus[("nonlinear", "plant")], "plant")
    ys = [v.name for v in cmd.modelVariables if v.name.startswith("y_")]
    y_in, y_out = [cv[n] for n in ys], [pv[n[2:]] for n in ys]
    u_out, u_in = [cv[f"u_{a}"] for a in "xyz"], [pv[f"u_{a}"] for a in "xyz"]
    X = []
    for k in range(N):
        y = p.getReal(y_out)
        X.append(y)
        c.setReal(y_in, y)
        c.doStep(k * Ts, Ts)
        p.setReal(u_in, c.getReal(u_out))
        p.doStep(k * Ts, Ts)
    c.freeInstance()
    p.freeInstance()
    X = np.array(X)
    res = afmgen.simulate(model, "nonlinear", t_end=(N - 1) * Ts, dt=Ts, record_every=1)
    W = np.hstack([res.x_t, res.v_t, res.x_p, res.v_p])
    fns = d.loop.functions
    t, w, pr = cs.SX.sym("t"), cs.SX.sym("w", 12), cs.SX.sym("p", abi.P.size)
    u = fns["control"](t, w, pr)
    udot = cs.Function("udot", [t, w, pr], [cs.jacobian(u, w) @ fns["rhs"](t, w, pr) + cs.jacobian(u, t)]).map(N)
    ud = np.array(udot(res.t[None, :], W.T, np.repeat(reference_parameters(model, "zero")[:, None], N, 1)))
    bound = sampling_bound(d, Ts, res.t, ud)
    dev = np.abs(X - W)
    assert np.all(dev[:, 0:3] <= bound[:, 0:3])
    assert np.max(dev[:, 0:3] / np.maximum(bound[:, 0:3], 1e-300)) > 0.3
    e0 = np.max(np.abs(model.initial.x_t))
    assert np.max(dev[:, 0:3]) < 1e-4 * e0  # 0.01 % of the initial error
    # and it is the sampled-data run of `afmgen simulate --sampled` (the same controller C and
    # plant kernel; the two RK4 loops round differently in the last bits)
    fw = simulate_sampled(model, "nonlinear", t_end=(N - 1) * Ts, record_every=1)
    assert fw.x.shape == (N, 12)
    assert np.max(np.abs(X - fw.x)[:, 0:3]) <= 1e-12 * e0


def test_the_binary_is_an_entry_of_the_shared_cache(model, tmp_path, monkeypatch):
    """The FMU's binary is made by afmgen.cache like a build (publish_folder, under its
    lock), into <cache>/fmu/<key>/, and a second export reads it from there."""
    from afmgen import cache

    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path))
    made = []
    publish = cache.publish_folder

    def spy(entry, fill, check):
        got, was_there = publish(entry, fill, check)
        made.append((entry, was_there))
        return got, was_there

    monkeypatch.setattr(cache, "publish_folder", spy)
    desc = afmgen.describe(model, "nonlinear")
    first, again = F.export(desc, "plant"), F.export(desc, "plant")
    fmu_entries = [(e, hit) for e, hit in made if e.parent == tmp_path / "fmu"]
    assert [hit for _, hit in fmu_entries] == [False, True] and fmu_entries[0][0] == fmu_entries[1][0]
    entry = fmu_entries[0][0]
    assert (entry / "build.json").is_file() and entry.with_name(entry.name + ".lock").is_file()
    with zipfile.ZipFile(io.BytesIO(first.data)) as zf:
        shipped = zf.read(f"binaries/{F.PLATFORM}/{first.name}.so")
    assert shipped == (entry / f"{first.name}.so").read_bytes()
    assert not first.cached and again.cached and again.data == first.data


def test_rebuilt_from_sources_is_bit_identical(fmus, tmp_path):
    """FMPy's build step (fmpy.build.build_platform_binary: CMake and the C compiler) on the
    FMU's sources/ alone, without the shipped binary: the same outputs, bit for bit."""
    from fmpy.build import build_platform_binary

    src = fmus[("combined-hgo", "closed-loop")]
    folder = tmp_path / "unzipped"
    with zipfile.ZipFile(src) as zf:
        zf.extractall(folder)
    shutil.rmtree(folder / "binaries")
    build_platform_binary(folder, build_dir=tmp_path)
    assert (folder / "binaries" / "linux64" / f"{src.stem}.so").is_file()
    kw = dict(stop_time=2e-6, output_interval=1e-7)
    a, b = simulate_fmu(str(src), **kw), simulate_fmu(str(folder), **kw)
    assert a.dtype == b.dtype and len(a) == 21
    for name in a.dtype.names:
        assert a[name].tobytes() == b[name].tobytes(), name


def test_fmu_runs_clean_under_asan_ubsan(fmus, tmp_path):
    """tests/c/fmu_harness.c and the FMU's sources/ under clang's ASan/UBSan: instantiate,
    setup, steps, FMU state round trip, refused calls, reset, free; no sanitizer report."""
    clang = shutil.which("clang")
    assert clang, "clang is not installed (make tools installs it from Debian's packages)"
    cases = [(("nonlinear", "controller"), 1e-9), (("nonlinear", "plant"), 2e-9), (("combined-hgo", "closed-loop"), 2e-9)]
    cmds = []
    for key, step in cases:
        folder = tmp_path / key[1]
        with zipfile.ZipFile(fmus[key]) as zf:
            zf.extractall(folder)
        md = read_model_description(str(fmus[key]))
        n_real = sum(v.type == "Real" for v in md.modelVariables)
        sources = [str(folder / "sources" / f) for f in md.buildConfigurations[0].sourceFileSets[0].sourceFiles]
        cmds.append([clang, "-O1", "-g", "-std=c99", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                     "-ffp-contract=off", f"-I{folder / 'sources'}", f'-DFMU_GUID_TEXT="{md.guid}"', f"-DN_REAL={n_real}",
                     f"-DSTEP={step!r}", "-DN_STEPS=200", "-o", str(folder / "harness"), HARNESS, *sources, "-lm"])
    builds = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in cmds]
    for b in builds:
        _, err = b.communicate(timeout=300)
        assert b.returncode == 0, err[-2000:]
    for key, _ in cases:
        r = subprocess.run([str(tmp_path / key[1] / "harness")], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0 and r.stderr == "", (key, r.stdout[-2000:], r.stderr[-2000:])
        assert r.stdout.splitlines()[-1].startswith("ok ") and "2.0 default" in r.stdout


# --------------------------------------------------------------------------------------
# the command line


def test_cli_writes_the_fmu(tmp_path, capsys):
    code, out, err = run_cli(["fmu", "pd", "--kind", "plant", "--out", tmp_path / "new"], capsys)
    assert code == 0 and err == ""
    path = tmp_path / "new" / "pd_plant.fmu"
    assert out.startswith(f"wrote {path} (GUID {{") and validate_fmu(str(path)) == []


def _unstable_model(tmp_path):
    from afmgen.paths import DEFAULT_MODEL

    text = DEFAULT_MODEL.read_text()
    assert "\nTs = 1e-9 " in text
    path = tmp_path / "ts1us.toml"
    path.write_text(text.replace("\nTs = 1e-9 ", "\nTs = 1e-6 "))
    return path


@pytest.mark.parametrize("args,message", [
    (["nope", "--kind", "plant"], "afmgen: scenario: must be one of linear, nonlinear, pd, combined-hgo, cascaded-ehgo, got 'nope'"),
    (["nonlinear", "--kind", "observer"], "afmgen: --kind: must be one of controller, plant, closed-loop, got 'observer'"),
    (["nonlinear", "--kind", "plant", "--float32"], "afmgen: --float32: applies to --kind controller only, got --kind plant"),
    (["nonlinear", "--kind", "controller", "--model", "UNSTABLE"],
     "afmgen: export: nonlinear: the sampled loop at Ts = 1e-06 s is unstable (spectral radius 61.69; its growing "
     "mode: 500 kHz (modulo the sample rate) on z); the continuous law sampled at Ts: the largest stable Ts is 2.36e-08 s (or "
     "firmware.law = \"dlqr\", a law designed at Ts); use --force to export it anyway"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    args = [str(_unstable_model(tmp_path)) if a == "UNSTABLE" else a for a in args]
    code, stdout, err = run_cli(["fmu", *args, "--out", out], capsys)
    assert code == 2 and stdout == "" and err == message + "\n"
    assert not out.exists()


def test_unwritable_output_is_refused(tmp_path, capsys):
    afile = tmp_path / "file"
    afile.write_text("")
    code, _, err = run_cli(["fmu", "nonlinear", "--kind", "plant", "--out", afile], capsys)
    assert code == 2 and err == f"afmgen: --out: {str(afile)!r} is a file, not a folder\n"
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    code, _, err = run_cli(["fmu", "nonlinear", "--kind", "plant", "--out", ro], capsys)
    assert code == 2 and err == f"afmgen: --out: folder {str(ro)!r} is not writable (read-only, mode 555)\n"
    assert list(ro.iterdir()) == []


def test_force_exports_an_unstable_controller_with_a_warning(tmp_path, capsys):
    code, out, err = run_cli(["fmu", "nonlinear", "--kind", "controller", "--model", _unstable_model(tmp_path), "--force",
                              "--out", tmp_path], capsys)
    assert code == 0 and out.startswith("wrote ")
    assert err.startswith("afmgen: nonlinear: WARNING: generated with --force: the sampled loop at Ts = 1e-06 s is unstable")
    path = tmp_path / "nonlinear_controller.fmu"
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
        assert "WARNING: generated with --force" in zf.read("sources/nonlinear_ctrl.c").decode().split("*/")[0]
    assert "WARNING: generated with --force: the sampled loop at Ts = 1e-06 s" in root.get("description")
    assert validate_fmu(str(path)) == []
    r = simulate_fmu(str(path), stop_time=3e-6)
    assert len(r) == 4
