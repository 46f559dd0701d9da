"""What afmgen hands to its users: the .npz (every field and its meta), the raster
summary, the standalone main (--help, CSV header with units), the firmware header's build
identity, and model files that leave out the sections no scenario uses."""

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from afmgen.codegen import c_name, generate
from afmgen.design import describe
from afmgen.errors import InputError
from afmgen.paths import DEFAULT_MODEL, GENERATED_DIR
from afmgen.run import runtime
from afmgen.report.summary import line_tracking, summary
from afmgen.run.runtime import simulate, write_npz
from afmgen.modelfile import facts, parse_model, with_changes

TEXT = DEFAULT_MODEL.read_text()
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]


def _gcc():
    path = shutil.which("gcc")
    if path is None:
        pytest.fail("gcc is not installed")
    return path


# --- the .npz ------------------------------------------------------------------------


@pytest.mark.parametrize("scenario,reference", [("nonlinear", "raster"), ("combined-hgo", "zero")])
def test_npz_round_trip_has_every_field(model, scenario, reference, tmp_path):
    """Every array of Result.arrays() comes back unchanged, x_ref, v_ref and e_1 among
    them, and meta carries z_b, K_t, the tip-sample constants and their units."""
    res = simulate(model, scenario, reference=reference, t_end=2e-5, record_every=50)
    out = tmp_path / "run.npz"
    write_npz(res, out)
    data = np.load(out)
    arrays = res.arrays()
    assert {"x_ref", "v_ref", "e_1"} <= set(arrays)
    assert set(data.files) == set(arrays) | {"meta"}
    for name, want in arrays.items():
        assert np.array_equal(data[name], want), name
    n = len(res.t)
    for name in ("x_ref", "v_ref", "e_1"):
        assert data[name].shape == (n, 3)
    assert np.array_equal(data["x_ref"], res.x_ref) and np.array_equal(data["v_ref"], res.v_ref)
    assert np.array_equal(data["e_1"], res.e_1) and np.array_equal(data["e_1"], data["x_t"] - data["x_ref"])
    if reference == "raster":
        assert np.max(np.abs(data["x_ref"][:, 0])) > 0 and np.max(np.abs(data["v_ref"][:, 0])) > 0

    meta = json.loads(str(data["meta"]))
    assert meta == json.loads(json.dumps(res.meta))
    desc = describe(model, scenario)
    p = model.plant
    assert meta["z_b"] == desc.z_b == pytest.approx((p.R_H / (30 * p.A_H)) ** (1 / 6), rel=1e-15)
    assert meta["K_t"] == [k / p.epsilon**2 for k in p.k_t_star]  # (2.10) K_t = K_t*/eps^2
    for key in ("A_H", "R_H", "r_t", "epsilon", "m_t"):
        assert meta[key] == getattr(p, key), key
    assert meta["units"] == {
        "dt": "s", "t_end": "s", "largest_stable_step": "s", "u_max": "V", "z_b": "m", "K_t": "N/m", "m_t": "kg",
        "A_H": "J", "R_H": "J m^6", "r_t": "m", "epsilon": "1", "reference_parameters.amplitude_x": "m",
        "reference_parameters.line_period": "s", "reference_parameters.line_step_y": "m"}
    ras = model.raster
    want = [ras.amplitude_x, ras.line_period, ras.line_step_y] if reference == "raster" else [0.0, ras.line_period, 0.0]
    assert list(meta["reference_parameters"].values()) == want


# --- the raster summary -----------------------------------------------------------------


@pytest.fixture(scope="module")
def raster_3ms(model):
    """Three line periods of the raster, ending on a y step (t_end = 3 T)."""
    # 997 steps between rows: no row falls on a turnaround's edge (multiples of T/20) within 3 T
    return simulate(model, "nonlinear", reference="raster", t_end=3 * model.raster.line_period, record_every=997)


def test_line_tracking_leaves_out_the_turnarounds(model, raster_3ms):
    """Per line: RMS and max of |e_1| x, y over the samples farther than 5 % of the line
    period from every y step and x reversal, checked against the reference's own events."""
    res = raster_3ms
    T = model.raster.line_period
    per_line = line_tracking(res)
    assert [r["line"] for r in per_line] == [0, 1, 2] and all(r["complete"] for r in per_line)
    quarters = [k for k in range(13) if k % 4 != 2]  # y steps at n T, x reversals at (n + 1/4) T and (n + 3/4) T
    events = np.array([k * T / 4 for k in quarters])
    x_rev = np.array([k * T / 4 for k in quarters if k % 4])
    corner = np.abs(np.interp(x_rev, res.t, res.x_ref[:, 0]))
    assert np.allclose(corner, model.raster.amplitude_x, rtol=1e-2)  # the triangle's corners
    far = np.min(np.abs(res.t[:, None] - events[None, :]), axis=1) >= 0.05 * T
    for r in per_line:
        k = far & (res.t >= r["t0"]) & (res.t < r["t1"] * (1 - 1e-12))
        assert r["samples"] == k.sum() == pytest.approx(0.7 * T / (997 * res.meta["dt"]), abs=3)
        e = np.abs(res.e_1[k, 0:2])
        assert r["rms"] == pytest.approx(np.sqrt(np.mean(e**2, axis=0)).tolist(), rel=1e-12)
        assert r["max"] == pytest.approx(np.max(e, axis=0).tolist(), rel=1e-12)
    # away from the turnarounds the scan is tracked far better than at the y steps
    assert per_line[-1]["max"][0] < 0.01 * model.raster.amplitude_x
    assert per_line[-1]["max"][1] < 0.5 * model.raster.line_step_y


def test_raster_summary_reports_the_scan_and_the_step_at_t_end(model, raster_3ms):
    text = summary(raster_3ms)
    lines = text.splitlines()
    assert "raster tracking |e1| per line of 0.001 s, turnarounds excluded" in text
    assert "within 5% of the line period of a y step or an x reversal" in text
    head = next(line for line in lines if line.startswith("axis   RMS last line [m]"))
    assert "max last line [m]" in head and "RMS lines 1-3 [m]" in head and "max lines 1-3 [m]" in head
    last = line_tracking(raster_3ms)[-1]
    row = {line.split()[0]: line.split() for line in lines[lines.index(head) + 1:lines.index(head) + 3]}
    for i, a in enumerate("xy"):
        assert float(row[a][1]) == pytest.approx(last["rms"][i], rel=1e-4)
        assert float(row[a][2]) == pytest.approx(last["max"][i], rel=1e-4)
    assert "(last line: line 3 of 3, t = 0.002 .. 0.003 s)" in text
    # the last row is the y step at t_end: said so, with the error just before the step
    y = next(line for line in lines if line.startswith("  y "))
    assert y.split()[1].endswith("*") and float(y.split()[1][:-1]) == pytest.approx(model.raster.line_step_y, rel=0.05)
    note = next(line for line in lines if line.startswith("* y: "))
    assert "is at a y step of the raster reference" in note and "not a steady-state error" in note
    before = float(note.split("the last row before it ")[1].split()[0])
    assert raster_3ms.t[-1] == pytest.approx(3e-3) and raster_3ms.t[-2] < 3e-3
    assert before == pytest.approx(abs(raster_3ms.e_1[-2, 1]), rel=1e-4) and before < 0.05 * model.raster.line_step_y
    assert not any(line.startswith("* x: ") for line in lines)


def test_summary_without_a_step_at_t_end(model):
    """Ending mid-line: no note; ending in an x turnaround: the note names the reversal;
    the zero reference: no tracking lines at all."""
    mid = summary(simulate(model, "nonlinear", reference="raster", t_end=1.5e-3, record_every=500))
    assert "* " not in mid and "(last line: line 1 of 1, t = 0 .. 0.001 s)" in mid
    corner = summary(simulate(model, "nonlinear", reference="raster", t_end=0.77e-3, record_every=500))
    assert "* x: the final row (t = 0.00077 s) is 2e-05 s after a reversal of the x triangle" in corner
    assert "(last line: line 1, incomplete, t = 0 .. 0.00077 s)" in corner
    zero = summary(simulate(model, "pd", t_end=1e-5, record_every=500))
    assert "raster tracking" not in zero and "*" not in zero


# --- the standalone main ------------------------------------------------------------------


def _expected_header(scenario):
    j = json.loads((GENERATED_DIR / scenario / "design.json").read_text())

    def unit(u):
        return u.replace("/s^2", "_per_s2").replace("/s", "_per_s")

    cols = ["t_s"]
    for name, u in facts.PLANT_STATES:
        cols += [f"{name}_{a}_{unit(u)}" for a in "xyz"]
    for name in j["observer_states"]:
        cols += [f"{name}_{a}_{unit(facts.observer_unit(name))}" for a in "xyz"]
    return cols + ["u_x_V", "u_y_V", "u_z_V", "f_ts_N"], j


@pytest.fixture(scope="module")
def mains(tmp_path_factory):
    """The committed standalone mains of a state-feedback and an output-feedback scenario."""
    gcc, out, procs = _gcc(), tmp_path_factory.mktemp("mains"), {}
    for scenario in ("pd", "cascaded-ehgo"):
        p, d = c_name(scenario), GENERATED_DIR / scenario
        exe = out / f"main_{p}"
        procs[scenario] = (exe, subprocess.Popen(
            [gcc, "-O1", *STRICT, f"-I{d}", "-o", str(exe), str(d / f"main_{p}.c"), str(d / f"{p}_sim.c"),
             str(d / f"{p}_kernels.c"), "-lm"], stderr=subprocess.PIPE, text=True))
    exes = {}
    for scenario, (exe, proc) in procs.items():
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-3000:]
        exes[scenario] = exe
    return exes


@pytest.mark.parametrize("scenario", ["pd", "cascaded-ehgo"])
@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_main_help(model, mains, scenario, flag):
    r = subprocess.run([str(mains[scenario]), flag], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stderr == ""
    text = r.stdout
    p = c_name(scenario)
    assert text.startswith(f"usage: main_{p} [t_end_s [dt_s [zero|raster [u_max_V]]]]")
    sc = model.scenarios[scenario]
    assert f"simulated time [s] (default {sc.options.t_end:g})" in text
    assert f"fixed step [s] (default {sc.options.dt:g})" in text
    assert "reference (default zero)" in text and "saturation bound of |u| per axis [V] (default: none)" in text
    assert f"every {sc.options.record_every} steps" in text and f"integrator {sc.fixed_integrator}" in text
    cols, _ = _expected_header(scenario)
    lines = text.splitlines()
    described = lines[lines.index("columns:") + 1:]
    described = described[:next(i for i, line in enumerate(described) if not line.startswith("  "))]
    assert [n for line in described for n in line.strip().split(": ")[0].split(",")] == cols
    for line in described:  # each group: what it is and its unit
        assert re.fullmatch(r"  [\w,]+: .+ \[(s|m|m/s|m/s\^2|V|N)\]", line), line
    assert "exit code: 0 success, 2 bad arguments, 3 numerical fault" in text


@pytest.mark.parametrize("scenario", ["pd", "cascaded-ehgo"])
def test_main_csv_header_names_every_column_with_its_unit(mains, scenario):
    cols, j = _expected_header(scenario)
    args = ["4e-8", str(j["options"]["dt"]), "raster", "1.9"]
    r = subprocess.run([str(mains[scenario]), *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split(",") == cols and len(set(cols)) == len(cols) == 1 + j["n_w"] + 3 + 1
    rows = [[float(v) for v in line.split(",")] for line in lines[1:]]
    assert len(rows) >= 2 and all(len(row) == len(cols) for row in rows)
    first = dict(zip(cols, rows[0]))
    x0 = j["x0"]
    assert first["t_s"] == 0.0
    assert [first[f"x_t_{a}_m"] for a in "xyz"] == x0[0:3]
    assert [first[f"x_p_{a}_m"] for a in "xyz"] == x0[6:9]


def test_main_refuses_extra_arguments(mains):
    r = subprocess.run([str(mains["pd"]), "1e-8", "1e-9", "zero", "1", "extra"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == "" and "--help" in r.stderr


# --- the firmware header's identity ---------------------------------------------------------


def _macros(text):
    return dict(re.findall(r"^#define (\w+) (\S+)", text, flags=re.M))


@pytest.mark.parametrize("suffix", ["", "_f32"])
def test_firmware_header_names_its_build_and_z_b(model, suffix):
    desc = describe(model, "nonlinear")
    files = generate(model, "nonlinear")
    Q = f"NONLINEAR{suffix.upper()}_CTRL_"
    m = _macros(files[f"nonlinear_ctrl{suffix}.h"])
    assert m[f"{Q}BUILD"] == f"0x{desc.sha256[:16]}ULL"
    z_b = m[f"{Q}Z_B"]
    if suffix:
        assert z_b.endswith("f") and np.float32(z_b[:-1]) == np.float32(desc.z_b)
    else:
        assert float(z_b) == desc.z_b
    assert f"#if !defined({Q}BUILD) || {Q}BUILD != 0x{desc.sha256[:16]}ULL" in files[f"nonlinear_ctrl{suffix}.c"]


@pytest.mark.parametrize("scenario", ["pd", "combined-hgo"])
def test_firmware_source_refuses_a_header_of_another_build(model, scenario, tmp_path):
    """The committed <p>_ctrl*.c compiles strictly with its own header and stops with
    #error against the header of the same scenario generated with another [firmware] Ts."""
    gcc = _gcc()
    p = c_name(scenario)
    # 1 us is beyond the thesis law's stable rate: written with force, as a user would for a test bench
    other = generate(with_changes(model, {("firmware", "Ts"): 1e-6}, "1 us"), scenario, force=True)
    for suffix in ("", "_f32"):
        header, source = f"{p}_ctrl{suffix}.h", f"{p}_ctrl{suffix}.c"
        own = GENERATED_DIR / scenario
        assert _macros(other[header])[f"{(p + suffix).upper()}_CTRL_BUILD"] != \
            _macros((own / header).read_text())[f"{(p + suffix).upper()}_CTRL_BUILD"]
        r = subprocess.run([gcc, *STRICT, "-c", "-o", str(tmp_path / "own.o"), str(own / source)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and r.stderr == "", r.stderr
        mixed = tmp_path / f"mixed{suffix}"
        mixed.mkdir()
        (mixed / header).write_text(other[header])
        (mixed / source).write_text((own / source).read_text())
        r = subprocess.run([gcc, *STRICT, "-c", "-o", str(mixed / "x.o"), str(mixed / source)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode != 0
        assert "#error" in r.stderr and "the header and source come from different builds" in r.stderr
        assert not (mixed / "x.o").exists()


# --- optional sections ---------------------------------------------------------------------


def _section(name):
    """The text of section [name] of the thesis model, up to the next section."""
    m = re.search(rf"^\[{re.escape(name)}\].*?(?=^\[)", TEXT, flags=re.S | re.M)
    assert m, name
    return m.group(0)


def _scenario_line(name):
    m = re.search(rf"^{re.escape(name)} = .*\n", TEXT, flags=re.M)
    assert m, name
    return m.group(0)


def _without(*parts, text=TEXT):
    for part in parts:
        assert part in text, part
        text = text.replace(part, "", 1)
    return text


NO_CASCADE = _without(_section("observer.cascaded"), _scenario_line("cascaded-ehgo"))
STATE_FEEDBACK_ONLY = _without(_section("observer.combined"), _section("observer.cascaded"),
                               _scenario_line("combined-hgo"), _scenario_line("cascaded-ehgo"))
NO_LINEAR = _without(_section("controller.linear"), _scenario_line("linear"))
NONLINEAR_ONLY = _without(_section("controller.linear"), _section("controller.pd"), _section("observer.combined"),
                          _section("observer.cascaded"), _scenario_line("linear"), _scenario_line("pd"),
                          _scenario_line("combined-hgo"), _scenario_line("cascaded-ehgo"))


def _sub(old, new, text):
    assert old in text, old
    return text.replace(old, new, 1)


GOOD = [
    (NO_CASCADE, ["linear", "nonlinear", "pd", "combined-hgo"], ["combined"], ["linear", "nonlinear"]),
    (STATE_FEEDBACK_ONLY, ["linear", "nonlinear", "pd"], [], ["linear", "nonlinear"]),
    (NO_LINEAR, ["nonlinear", "pd", "combined-hgo", "cascaded-ehgo"], ["combined", "cascaded"], ["nonlinear"]),
    (NONLINEAR_ONLY, ["nonlinear"], [], ["nonlinear"]),
]


@pytest.mark.parametrize("text,scenarios,observers,weights", GOOD)
def test_unused_sections_may_be_left_out(text, scenarios, observers, weights):
    m = parse_model(text, name="model.toml")
    assert list(m.scenarios) == scenarios
    assert sorted(m.observers) == sorted(observers) and sorted(m.weights) == sorted(weights)
    assert m.pd_weights == ("nonlinear" if "pd" in scenarios else None)


BAD_SECTIONS = [
    (_without(_section("observer.cascaded")),
     "model.toml: scenarios.cascaded-ehgo: needs [observer.cascaded], which is missing"),
    (_without(_section("observer.combined"), _section("observer.cascaded")),
     "model.toml: scenarios.combined-hgo: needs [observer.combined], which is missing"),
    (_without(_section("controller.linear")),
     "model.toml: scenarios.linear: needs [controller.linear], which is missing"),
    (_without(_section("controller.pd")),
     "model.toml: scenarios.pd: needs [controller.pd], which is missing"),
    (_sub('saturation_source = "nonlinear"', 'saturation_source = "linear"',
          _without(_section("controller.nonlinear"), _scenario_line("nonlinear"), _scenario_line("combined-hgo"),
                   _scenario_line("cascaded-ehgo"))),
     'model.toml: scenarios.pd: needs [controller.nonlinear] (controller.pd.weights = "nonlinear"), which is missing'),
    (_sub('law = "thesis" ', 'law = "dlqr" ', NO_LINEAR),
     'model.toml: firmware.dlqr_weights: needs [controller.linear] (firmware.law = "dlqr"), which is missing'),
    (_without(*(_section(s) for s in ("controller.linear", "controller.nonlinear", "controller.pd"))),
     "model.toml: scenarios.linear: needs [controller.linear], which is missing"),
]


@pytest.mark.parametrize("text,message", BAD_SECTIONS)
def test_a_scenario_that_needs_a_missing_section(text, message):
    with pytest.raises(InputError) as info:
        parse_model(text, name="model.toml")
    assert str(info.value) == message
    assert "\n" not in str(info.value)


def test_with_changes_on_a_model_without_a_section():
    m = parse_model(NO_LINEAR, name="model.toml")
    assert m.firmware.dlqr_weights == "linear"
    with pytest.raises(InputError, match=r'^firmware.dlqr_weights: needs \[controller.linear\] \(firmware.law = "dlqr"\)'):
        with_changes(m, {("firmware", "law"): "dlqr"}, "sampled")
    assert with_changes(m, {("firmware", "law"): "dlqr", ("firmware", "dlqr_weights"): "nonlinear"}, "ok").firmware.law == "dlqr"
    with pytest.raises(InputError) as info:
        with_changes(m, {("controller", "linear", "q_e1"): 1.0}, "no such section")
    assert str(info.value) == "controller.linear.q_e1: [controller.linear] is missing from model.toml"


@pytest.fixture(scope="module")
def no_cascade():
    return parse_model(NO_CASCADE, name="no_cascade.toml")


@pytest.mark.parametrize("scenario", ["linear", "nonlinear", "pd", "combined-hgo"])
def test_a_model_without_the_cascade_generates_and_simulates(no_cascade, model, scenario):
    """Leaving out [observer.cascaded] and its scenario changes nothing of the others
    but the model file named in their banners and parameters: the same closed loop, the
    same numbers."""
    files = generate(no_cascade, scenario)
    p = c_name(scenario)
    assert "no_cascade.toml" in files[f"{p}_sim.c"]
    j = json.loads(files["design.json"])
    assert "cascaded" not in j["parameters"]["observer"]
    base = json.loads((GENERATED_DIR / scenario / "design.json").read_text())
    assert j["design_matrices"] == base["design_matrices"] and j["linearisation"] == base["linearisation"]
    got = simulate(no_cascade, scenario, reference="raster", t_end=2e-5, record_every=100)
    want = simulate(model, scenario, reference="raster", t_end=2e-5, record_every=100)
    assert np.array_equal(got.x, want.x) and np.array_equal(got.u, want.u)
    assert got.meta["model_file"] == "no_cascade.toml" and got.meta["code_sha256"] != want.meta["code_sha256"]
    with pytest.raises(InputError, match="scenario: must be one of linear, nonlinear, pd, combined-hgo, got 'cascaded-ehgo'"):
        simulate(no_cascade, "cascaded-ehgo")


def test_runtime_meta_units_cover_the_meta(model):
    """Every key of META_UNITS is a key of the meta (dotted keys: of its sub-table)."""
    res = simulate(model, "pd", t_end=1e-6, record_every=100)
    for key in runtime.META_UNITS:
        node = res.meta
        for part in key.split("."):
            node = node[part]


def test_verify_and_report_name_what_they_need(tmp_path):
    """`afmgen verify` checks the nonlinear design's conditions and `afmgen report` compares
    the linear and nonlinear scenarios: on a model without them each is one line naming
    what is missing, raised before anything is written."""
    from afmgen.report.document import build
    from afmgen.verify import verify

    no_nonlinear = parse_model(_sub('saturation_source = "nonlinear"', 'saturation_source = "linear"',
                                    _without(_section("controller.nonlinear"), _section("controller.pd"),
                                             _section("observer.combined"), _section("observer.cascaded"),
                                             _scenario_line("nonlinear"), _scenario_line("pd"),
                                             _scenario_line("combined-hgo"), _scenario_line("cascaded-ehgo"))),
                               name="model.toml")
    with pytest.raises(InputError) as info:
        verify(no_nonlinear)
    assert str(info.value) == ("model.toml: verify: needs [controller.nonlinear] (Appendices A and B are conditions "
                               "of the nonlinear design), which is missing")
    with pytest.raises(InputError) as info:
        build(parse_model(NO_LINEAR, name="model.toml"), tmp_path / "report")
    assert str(info.value) == ("model.toml: report: needs the scenarios 'linear' and 'nonlinear' (the ε sweeps and "
                               "the region of attraction compare them); missing: linear")
    assert not (tmp_path / "report").exists()
