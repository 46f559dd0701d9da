"""The documented Python API (docs/api.md) and its example run as a user would run them."""

import runpy
import sys

import numpy as np
import pytest

import afmgen
from conftest import ROOT


def test_api_example_runs(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["api.py", str(tmp_path)])
    try:
        runpy.run_path(str(ROOT / "examples" / "api.py"), run_name="__main__")
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "wrote" in out and (tmp_path / "nonlinear_raster.npz").exists()
    data = np.load(tmp_path / "nonlinear_raster.npz")
    assert data["x_t"].shape[1] == 3


def test_result_names_the_reference_and_e_1(model):
    res = afmgen.simulate(model, "nonlinear", reference="raster", t_end=2e-5, record_every=100)
    assert np.array_equal(res.e_1, res.x_t - res.x_ref)
    assert res.x_ref.shape == res.v_ref.shape == (len(res.t), 3)
    # the raster's x reference is the triangle of amplitude 5 nm starting at 0, rising at 4A/T
    ras = model.raster
    assert np.allclose(res.v_ref[1:, 0], 4 * ras.amplitude_x / ras.line_period)
    assert np.allclose(res.x_ref[:, 0], 4 * ras.amplitude_x / ras.line_period * res.t, rtol=0, atol=1e-21)


def test_public_names_resolve():
    for name in afmgen.__all__:
        assert getattr(afmgen, name) is not None
    assert afmgen.describe is afmgen.design.describe


def test_verify_is_callable_after_its_package_was_imported():
    """`afmgen.verify(model)` is the API function even once `afmgen.verify.*` modules are
    imported (which makes `afmgen.verify` name the package)."""
    import afmgen.verify.check as check

    assert callable(afmgen.verify)
    assert afmgen.verify.verify is check.verify


def test_same_bytes_under_another_name_is_another_description(tmp_path):
    """The model file's name is part of a description (banners, design.json, meta), so two
    files with the same bytes are described apart."""
    text = (ROOT / "models" / "thesis.toml").read_text()
    (tmp_path / "a.toml").write_text(text)
    (tmp_path / "b.toml").write_text(text)
    a = afmgen.describe(afmgen.load_model(tmp_path / "a.toml"), "pd")
    b = afmgen.describe(afmgen.load_model(tmp_path / "b.toml"), "pd")
    assert (a.json()["model_file"], b.json()["model_file"]) == ("a.toml", "b.toml")
    assert a.sha256 != b.sha256 and a.design is b.design  # the design itself is shared: same numbers


def test_dir_lists_the_public_api():
    """dir(afmgen) is the public API: every lazy name of __all__, each of which resolves,
    and nothing private."""
    names = dir(afmgen)
    assert names == sorted(afmgen.__all__)
    assert {"simulate", "simulate_sampled", "simulate_many", "load_model", "describe", "generate", "verify", "Result",
            "write_npz", "InputError", "__version__"} <= set(names)
    assert not any(n.startswith("_") and n != "__version__" for n in names)
    for name in names:
        getattr(afmgen, name)


def test_summary_times_the_build_and_the_run_apart(model):
    """The run summary's speed is of the steps alone: a run's wall time is its build
    (compiling or loading the loop, setting it up) plus its steps, and steps/s divides
    by the second only."""
    import dataclasses

    from afmgen.report.summary import summary

    res = afmgen.simulate(model, "pd", t_end=1e-5, integrator="rk4", record_every=100)
    assert res.build_s > 0 and res.run_s > 0 and res.build_s + res.run_s == pytest.approx(res.wall_s, rel=1e-12)
    timed = dataclasses.replace(res, wall_s=3.0, build_s=2.5)  # 10_000 steps in 0.5 s of stepping
    assert timed.run_s == 0.5
    last = summary(timed).splitlines()[-1]
    assert last == f"steps 10000, rows {len(res.t)}, build 2.500 s, run 0.500 s, 2.000e+04 steps/s (of the run)"
    sampled = afmgen.simulate_sampled(model, "pd", t_end=2e-6)
    assert sampled.build_s > 0 and sampled.build_s + sampled.run_s == pytest.approx(sampled.wall_s, rel=1e-12)
    assert summary(sampled).splitlines()[-1].startswith(f"samples {sampled.steps}, rows {len(sampled.t)}, build ")


API_DOC = (ROOT / "docs" / "api.md").read_text()


def test_api_doc_names_what_afmgen_exports():
    """docs/api.md's list of the exported names is afmgen.__all__ (less the errors, named
    together, and __version__)."""
    import re

    listed = API_DOC.split("lists them:", 1)[1].split("and the errors", 1)[0]
    names = set(re.findall(r"`(\w+)`", listed))
    errors = {"AfmgenError", "InputError", "BuildError", "SimulationFault"}
    assert names == set(afmgen.__all__) - errors - {"__version__"}


def test_api_doc_plotting_example_runs(tmp_path, monkeypatch, model):
    """The example under "Plotting a run" runs as written and draws the asked panels."""
    block = API_DOC.split("## Plotting a run", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(tmp_path)
    scope = {"afmgen": afmgen, "model": model}
    exec(compile(block, "docs/api.md", "exec"), scope)
    assert (tmp_path / "nonlinear.png").stat().st_size > 10_000
    assert [ax.get_label() for ax in scope["fig"].axes] == ["tip:x", "tip:y", "tip:z", "u:x", "u:y", "u:z"]
