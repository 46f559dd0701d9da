"""Generated code: agreement with CasADi, determinism, committed generated/ reproducible."""

import json

import difflib

import numpy as np
import pytest

from afmgen.codegen import generate
from afmgen.design import describe
from afmgen.paths import GENERATED_DIR
from afmgen.run.runtime import simulator
from conftest import SCENARIOS, STATE_FEEDBACK


def _random_states(rng, n, n_w=12):
    scale = np.array([5e-9] * 3 + [1e-3] * 3 + [5e-9] * 3 + [1e-3] * 3 + [1e-6] * (n_w - 12))
    x = rng.standard_normal((n, n_w)) * scale
    x[:, 2] = np.abs(x[:, 2])  # keep the tip above the surface
    return x


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_generated_c_matches_casadi(model, scenario):
    """C kernels (through the generated wrapper) agree with CasADi's own evaluation to 1e-12."""
    st = describe(model, scenario).loop
    fns = st.functions
    sim, _ = simulator(model, scenario)
    rng = np.random.default_rng(7)
    p_ref = np.array([5e-9, 1e-3, 1e-9, 1.5, 1.5, 1.5, 1.0, 1.0, 1.0])  # the amplifier clips some of the commands
    for x, t in zip(_random_states(rng, 50, st.n_w), rng.uniform(0, 5e-3, 50)):
        want = np.array(fns["rhs"](t, x, p_ref)).ravel()
        got = sim.rhs(t, x, p_ref)
        scale = np.abs(want) + 1e-300
        assert np.max(np.abs(got - want) / np.maximum(scale, 1e-12 * np.max(np.abs(want)))) <= 1e-12
        u_want = np.array(fns["control"](t, x, p_ref)).ravel()
        u_got = sim.control(t, x, p_ref)
        assert np.allclose(u_got, u_want, rtol=1e-12, atol=1e-12 * np.max(np.abs(u_want)))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_committed_generated_tree_is_reproduced(model, scenario):
    """`make generate` reproduces generated/<scenario>/ byte for byte."""
    files = generate(model, scenario)
    folder = GENERATED_DIR / scenario
    built = {f"lib{scenario}.so", f"main_{scenario}"}  # what the folder's Makefile may add
    on_disk = sorted(p.name for p in folder.iterdir() if p.is_file() and p.name not in built)
    assert on_disk == sorted(files)
    for name, text in files.items():
        old = (folder / name).read_text()
        if old != text:
            diff = "".join(difflib.unified_diff(old.splitlines(True), text.splitlines(True),
                                                f"generated/{scenario}/{name}", "regenerated", n=2))
            pytest.fail(f"generated/{scenario}/{name} differs from what afmgen generates now; if the change "
                        f"is intended, run `make generate` and commit generated/.\n{diff[:6000]}")


def test_banner_names_model_and_hash(model):
    files = generate(model, "pd")
    for name in ("pd_kernels.c", "pd_sim.c", "pd_sim.h", "main_pd.c"):
        assert "model file thesis.toml" in files[name]
        assert model.sha256 in files[name]
    meta = json.loads(files["design.json"])
    assert meta["model_sha256"] == model.sha256
    assert meta["controller"] == "pd"


def test_design_json_holds_the_gains_in_the_code(model):
    """design.json's law_gains reproduce the compiled control law (affine in e, z, F_ts)."""
    files = generate(model, "nonlinear")
    K = {k: np.array(v) for k, v in json.loads(files["design.json"])["controller_notes"]["law_gains"].items()}
    sim, _ = simulator(model, "nonlinear")
    rng = np.random.default_rng(3)
    x = _random_states(rng, 1)[0]
    from afmgen.physics.model import axes_from_model, f_ts

    axes, tip = axes_from_model(model.plant)
    k_t = np.array([ax.k_t for ax in axes])
    e = np.concatenate([x[0:3], x[3:6]])
    z = np.concatenate([k_t * (x[6:9] - x[0:3]), axes[0].eps * k_t * (x[9:12] - x[3:6])])
    F = np.array([0.0, 0.0, f_ts(x[2], tip)])
    u = K["K_e"] @ e + K["K_z"] @ z + K["K_F"] @ F
    assert np.allclose(sim.control(0.0, x), u, rtol=1e-9, atol=1e-9 * np.max(np.abs(u)))


@pytest.mark.parametrize("scenario", STATE_FEEDBACK)
def test_collapsed_law_equals_the_definitions(model, scenario):
    """The linear map emitted into C equals the law built from its definitions (1e-12)."""
    from afmgen.design.laws import NUMPY_OPS, design
    from afmgen.design.loop import collapsed_law, law_matrix

    d = design(model, model.scenarios[scenario].controller)
    fast = collapsed_law(d, law_matrix(d))
    assert fast is not d.law
    rng = np.random.default_rng(11)
    for _ in range(20):
        e = rng.standard_normal(6) * np.array([5e-9] * 3 + [1e-3] * 3)
        z = rng.standard_normal(6) * np.array([1e-8] * 3 + [1e-3] * 3)
        F = np.array([0.0, 0.0, rng.standard_normal() * 1e-9])
        want = d.law(NUMPY_OPS, e, z, F)
        assert np.allclose(fast(NUMPY_OPS, e, z, F), want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want)))


def test_nonlinear_law_is_not_collapsed(model):
    """A law that is not linear in (e, z, F_ts) is emitted as written."""
    from afmgen.design.laws import Design
    from afmgen.design.loop import collapsed_law, law_matrix

    d = Design("toy", {}, {}, lambda ops, e, z, F: e[0:3] * e[3:6] + F)
    assert law_matrix(d) is None
    assert collapsed_law(d, law_matrix(d)) is d.law


def test_generating_a_scenario_solves_its_design_once(model, monkeypatch):
    """One `generate` of an output-feedback scenario (sim target, firmware maps, design.json)
    calls the controller's designer exactly once, and a second scenario with the same
    controller reuses that design."""
    from afmgen.design import description as Dd
    from afmgen.design import laws as L
    from afmgen.modelfile import with_changes

    fresh = with_changes(model, {("plant", "A_H"): model.plant.A_H}, "same values, new hash")
    calls = []
    real = L.DESIGNERS["nonlinear"]
    monkeypatch.setitem(L.DESIGNERS, "nonlinear", lambda m: calls.append(m.sha256) or real(m))
    generate(fresh, "combined-hgo")
    assert calls == [fresh.sha256]
    generate(fresh, "nonlinear")
    assert calls == [fresh.sha256]
    assert Dd.describe(fresh, "nonlinear") is Dd.describe(fresh, "nonlinear")


def _macros(text):
    """{name: value} of the object-like #define lines of a C header."""
    import re

    return dict(re.findall(r"^#define (\w+) (\S+)", text, flags=re.M))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_generated_code_states_the_facts(model, scenario, tmp_path):
    """Status codes and integrator ids of the generated headers and wrapper are those of
    afmgen.modelfile.facts, and afmgen.run.runtime's texts cover every fault."""
    from afmgen.modelfile import facts
    from afmgen.codegen import c_name
    from afmgen.run.runtime import STATUS_TEXT

    files = generate(model, scenario)
    p = c_name(scenario)
    P = p.upper()
    sim = _macros(files[f"{p}_sim.h"])
    for s in facts.SimStatus:
        assert sim[f"{P}_SIM_{s.name}"] == str(int(s))
    assert sim[f"{P}_SIM_NSTATUS"] == str(len(facts.SimStatus))
    for m in facts.INTEGRATORS:
        assert sim[f"{P}_SIM_{m.name.upper()}"] == str(m.id)
    assert sim[f"{P}_SIM_NINTEGRATORS"] == str(len(facts.INTEGRATORS))
    default = model.scenarios[scenario].fixed_integrator  # the main steps at a fixed dt
    assert sim[f"{P}_SIM_INTEGRATOR"] == f"{P}_SIM_{default.upper()}"
    for suffix in ("", "_f32"):
        ctrl = _macros(files[f"{p}_ctrl{suffix}.h"])
        Q = f"{(p + suffix).upper()}_CTRL_"
        assert {n: v for n, v in ctrl.items() if n.removeprefix(Q) in facts.CtrlStatus.__members__} == \
            {f"{Q}{s.name}": str(int(s)) for s in facts.CtrlStatus}
        assert ctrl[f"{Q}NSTATUS"] == str(len(facts.CtrlStatus))
    import importlib.util

    path = tmp_path / f"{p}_wrapper.py"
    path.write_text(files[path.name])
    spec = importlib.util.spec_from_file_location(f"facts_{p}_wrapper", path)
    wrapper = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(wrapper)
    assert wrapper.INTEGRATORS == facts.INTEGRATOR_ID
    assert wrapper.STATUS == {int(s): s.short for s in facts.SimStatus}
    assert set(STATUS_TEXT) == {int(s) for s in facts.SimStatus if s is not facts.SimStatus.OK}


STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]


def _compiler(name):
    import shutil

    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} is not installed (make tools installs clang from Debian's packages)")
    return path


def _defined(cc, header, folder):
    """Macros a header defines beyond the compiler's own."""
    import subprocess

    def dump(src):
        r = subprocess.run([cc, "-std=c99", "-E", "-dM", f"-I{folder}", "-x", "c", "-"], input=src,
                           capture_output=True, text=True, timeout=120, check=True)
        return {line.split()[1].split("(")[0] for line in r.stdout.splitlines() if line.startswith("#define ")}

    return dump(f'#include "{header}"\n') - dump("")


@pytest.mark.parametrize("cc", ["gcc", "clang"])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_sim_and_ctrl_headers_share_one_translation_unit(scenario, cc, tmp_path):
    """<p>_sim.h, <p>_kernels.h, <p>_ctrl.h and <p>_ctrl_f32.h of the committed tree are
    included in one translation unit and compiled strictly; each header's macros carry
    its own prefix (<P>_SIM_, <P>_CTRL_, <P>_F32_CTRL_), so no name is defined twice."""
    import subprocess

    from afmgen.codegen import c_name

    cc = _compiler(cc)
    p = c_name(scenario)
    P = p.upper()
    folder = GENERATED_DIR / scenario
    prefix = {f"{p}_sim.h": f"{P}_SIM_", f"{p}_ctrl.h": f"{P}_CTRL_", f"{p}_ctrl_f32.h": f"{P}_F32_CTRL_"}
    seen = {}
    for header in [*prefix, f"{p}_kernels.h"]:
        names = _defined(cc, header, folder)
        assert names, header
        if header in prefix:
            assert all(n.startswith(prefix[header]) for n in names), (header, sorted(names))
        for other, theirs in seen.items():
            assert not names & theirs, (header, other, sorted(names & theirs))
        seen[header] = names
    src = tmp_path / "both.c"
    src.write_text(
        "".join(f'#include "{h}"\n' for h in seen)
        + f"typedef char sim_and_ctrl_side_by_side[({P}_SIM_OK == {P}_CTRL_OK && {P}_CTRL_OK == {P}_F32_CTRL_OK"
        f" && {P}_SIM_NU == {P}_CTRL_NU && {P}_CTRL_NU == {P}_F32_CTRL_NU) ? 1 : -1];\n"
        f"int both(void) {{\n  {p}_ctx c;\n  {p}_f32_ctx f;\n  double x[{P}_SIM_NW];\n"
        f"  {p}_init(&c, 0);\n  {p}_f32_init(&f, 0);\n  x[0] = {p}_x0[0];\n"
        f"  return (int)sizeof(sim_and_ctrl_side_by_side) + (x[0] > 0.0) + {P}_SIM_INTEGRATOR + {P}_CTRL_NSTATUS;\n}}\n")
    r = subprocess.run([cc, *STRICT, "-c", f"-I{folder}", "-o", str(tmp_path / "both.o"), str(src)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def _generated_scenarios():
    return sorted(p.name for p in GENERATED_DIR.iterdir() if p.is_dir())


@pytest.mark.parametrize("cc", ["gcc", "clang"])
@pytest.mark.parametrize("scenario", _generated_scenarios())
def test_every_generated_c_file_compiles_warning_free(scenario, cc, tmp_path):
    """Every .c file of the committed generated/<scenario>/ (CasADi kernels included)
    compiles with `-std=c99 -Wall -Wextra -Wpedantic -Werror -c -I<folder>` without a
    single diagnostic, under gcc and under clang."""
    import subprocess

    cc = _compiler(cc)
    folder = GENERATED_DIR / scenario
    sources = sorted(folder.glob("*.c"))
    assert any(s.name.endswith("_kernels.c") for s in sources), sources
    for src in sources:
        r = subprocess.run([cc, *STRICT, "-c", f"-I{folder}", str(src)], cwd=tmp_path, capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0 and r.stderr == "", (src.name, r.stderr[-3000:])


def test_void_unused_parameters():
    """Only parameters a body does not mention are voided, after the declarations; one-line
    functions, prototypes and preprocessor lines are left alone."""
    from afmgen.codegen.sim import void_unused_parameters

    src = "\n".join([
        "int f(const double** arg, double* w, int mem) {",
        "  double a0, a1;",
        "  int k;",
        "  a0 = arg[0][0];",
        "  return 0;",
        "}",
        "void g(int mem) {",
        "}",
        "int h(void) {",
        "  return 0;",
        "}",
        "double sq(double x) { return x*x;}",
        "int proto(int a, int b);",
        "#define M(x) (x) {",
        "",
    ])
    want = src.replace("  int k;\n", "  int k;\n  (void)w; (void)mem;\n").replace("void g(int mem) {\n",
                                                                                     "void g(int mem) {\n  (void)mem;\n")
    assert void_unused_parameters(src) == want
