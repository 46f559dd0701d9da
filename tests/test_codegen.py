"""Generated code: agreement with CasADi, determinism, committed generated/ reproducible."""

import json

import difflib

import numpy as np
import pytest

from afmgen.codegen import generate
from afmgen.design import describe
from afmgen.paths import GENERATED_DIR
from afmgen.run.runtime import simulator

SCENARIOS = ["linear", "nonlinear", "pd", "combined-hgo", "cascaded-ehgo"]
STATE_FEEDBACK = ["linear", "nonlinear", "pd"]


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
    p_ref = np.array([5e-9, 1e-3, 1e-9, 1.5, 1.5, 1.5])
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
    from afmgen.spec import with_changes

    fresh = with_changes(model, {("plant", "A_H"): model.plant.A_H}, "same values, new hash")
    calls = []
    real = L.DESIGNERS["nonlinear"]
    monkeypatch.setitem(L.DESIGNERS, "nonlinear", lambda m: calls.append(m.sha256) or real(m))
    generate(fresh, "combined-hgo")
    assert calls == [fresh.sha256]
    generate(fresh, "nonlinear")
    assert calls == [fresh.sha256]
    assert Dd.describe(fresh, "nonlinear") is Dd.describe(fresh, "nonlinear")
