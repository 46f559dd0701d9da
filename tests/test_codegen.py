"""Generated code: agreement with CasADi, determinism, committed generated/ reproducible."""

import json

import casadi as cs
import numpy as np
import pytest

from afmgen.codegen import generate, kernels
from afmgen.paths import GENERATED_DIR
from afmgen.runtime import simulator

SCENARIOS = ["linear", "nonlinear", "pd"]


def _random_states(rng, n):
    scale = np.array([5e-9] * 3 + [1e-3] * 3 + [5e-9] * 3 + [1e-3] * 3)
    x = rng.standard_normal((n, 12)) * scale
    x[:, 2] = np.abs(x[:, 2])  # keep the tip above the surface
    return x


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_generated_c_matches_casadi(model, scenario):
    """C kernels (through the generated wrapper) agree with CasADi's own evaluation to 1e-12."""
    fns, _ = kernels(model, scenario)
    sim, _ = simulator(model, scenario)
    rng = np.random.default_rng(7)
    p_ref = np.array([5e-9, 1e-3, 1e-9])
    for x, t in zip(_random_states(rng, 50), rng.uniform(0, 5e-3, 50)):
        want = np.array(fns["rhs"](t, x, p_ref)).ravel()
        got = sim.rhs(t, x, p_ref)
        scale = np.abs(want) + 1e-300
        assert np.max(np.abs(got - want) / np.maximum(scale, 1e-12 * np.max(np.abs(want)))) <= 1e-12
        u_want = np.array(fns["control"](t, x, p_ref)).ravel()
        u_got = sim.control(t, x, p_ref)
        assert np.allclose(u_got, u_want, rtol=1e-12, atol=1e-12 * np.max(np.abs(u_want)))


def test_generation_is_deterministic(model):
    assert generate(model, "nonlinear") == generate(model, "nonlinear")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_committed_generated_tree_is_reproduced(model, scenario):
    """`make generate` reproduces generated/<scenario>/ byte for byte."""
    files = generate(model, scenario)
    folder = GENERATED_DIR / scenario
    built = {f"lib{scenario}.so", f"main_{scenario}"}  # what the folder's Makefile may add
    on_disk = sorted(p.name for p in folder.iterdir() if p.is_file() and p.name not in built)
    assert on_disk == sorted(files)
    for name, text in files.items():
        assert (folder / name).read_text() == text, name


def test_banner_names_model_and_hash(model):
    files = generate(model, "pd")
    for name in ("pd_kernels.c", "pd_sim.c", "pd_sim.h", "main_pd.c"):
        assert f"model file thesis.toml" in files[name]
        assert model.sha256 in files[name]
    meta = json.loads(files["design.json"])
    assert meta["model_sha256"] == model.sha256
    assert meta["controller"] == "pd"


def test_parameters_are_substituted(model):
    """No symbolic parameter survives into the kernels: every Function has only states as inputs."""
    fns, _ = kernels(model, "nonlinear")
    assert fns["rhs"].name_in() == ["t", "x", "p_ref"]
    assert not fns["rhs"].has_free()
