"""A run in a fresh process on a warm cache: it reads the run-time record, the build and
the derived results from disk, imports none of the design's packages, and gives the
same numbers as the run that filled the cache. A continuous run never computes the
firmware's sampled-data design, and a record of another model file or design code is
never read."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT

HEAVY = ("scipy", "sympy", "mpmath", "casadi")

# one command line in a fresh interpreter: its exit code, then the heavy packages it imported
_CHILD = """
import json, sys
from afmgen.cli import main
code = main(sys.argv[1:])
heavy = sorted(m for m in sys.modules if m.split('.')[0] in {heavy})
print(json.dumps({{"code": code, "heavy": heavy}}))
""".format(heavy=set(HEAVY))


def _fresh_process(args, cache):
    env = {**os.environ, "AFMGEN_CACHE_DIR": str(cache)}
    proc = subprocess.run([sys.executable, "-c", _CHILD, *map(str, args)], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=900)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("scenario, args", [
    ("combined-hgo", ["--reference", "zero", "--t-end", "2e-5", "--rtol", "1e-6"]),
    ("nonlinear", ["--reference", "raster", "--t-end", "2e-5", "--rtol", "1e-8"]),
])
def test_a_warm_first_run_imports_no_design_package_and_repeats_the_result(tmp_path, scenario, args):
    cache = tmp_path / "cache"
    outs = [tmp_path / "cold.npz", tmp_path / "warm.npz"]
    cold = _fresh_process(["simulate", scenario, *args, "--quiet", "--out", outs[0]], cache)
    warm = _fresh_process(["simulate", scenario, *args, "--quiet", "--out", outs[1]], cache)
    assert cold["code"] == 0 and warm["code"] == 0
    assert "casadi" in {m.split(".")[0] for m in cold["heavy"]}  # the cold run designed and built
    assert warm["heavy"] == []
    a, b = np.load(outs[0]), np.load(outs[1])
    assert sorted(a.files) == sorted(b.files)
    for name in a.files:
        if name != "meta":
            assert a[name].dtype == b[name].dtype and np.array_equal(a[name], b[name]), name
    ma, mb = json.loads(str(a["meta"])), json.loads(str(b["meta"]))
    assert ma == mb


def _variant(model, label):
    from afmgen.modelfile.schema import with_changes

    return with_changes(model, {("plant", "A_H"): model.plant.A_H * 1.0001}, label)


def test_a_continuous_run_on_a_fresh_cache_never_designs_the_firmware(model, tmp_path, monkeypatch):
    import afmgen.design.firmware as S
    from afmgen.design.description import describe
    from afmgen.run.runtime import simulate

    def refuse(*_a, **_k):
        raise AssertionError("the firmware's sampled-data design was computed")

    for name in ("firmware_design", "internal", "discretise", "maps"):
        monkeypatch.setattr(S, name, refuse)
    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path))
    variant = _variant(model, "fresh cache, no firmware")  # a description no earlier test has made
    res = simulate(variant, "combined-hgo", t_end=2e-6, rtol=1e-6)  # builds nonlinear's loop too (saturation)
    assert res.steps > 0 and np.all(np.isfinite(res.x))
    for sc in ("combined-hgo", "nonlinear"):
        d = describe(variant, sc)
        assert "firmware" not in d.__dict__ and "_json" not in d.__dict__ and "sha256" not in d.__dict__
        assert "loop_sha256" in d.__dict__


def test_the_loop_part_of_the_json_is_the_json_without_its_firmware(model):
    from afmgen.design.description import describe

    d = describe(model, "nonlinear")
    assert d.loop_json() == {k: v for k, v in d.json().items() if k != "firmware"}
    assert d.loop_sha256 != d.sha256


def test_a_stale_record_is_never_read(tmp_path, monkeypatch, fresh_memos):
    import afmgen.run.record as R
    from afmgen.design.description import describe
    from afmgen.run.derived import entry
    from afmgen.modelfile.schema import load_model

    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path / "cache"))
    path = tmp_path / "model.toml"
    text = (ROOT / "models" / "thesis.toml").read_text()
    path.write_text(text)
    m1 = load_model(path)
    r1 = R.record(m1, "nonlinear")
    assert np.array_equal(r1.loop.J, describe(m1, "nonlinear").loop.J)
    # poison the stored record: a read of it would be seen
    stored = entry(R.key_parts(m1, "nonlinear"))
    assert stored.is_file()
    j = json.loads(stored.read_text())
    j["J"] = np.zeros_like(np.array(j["J"])).tolist()
    stored.write_text(json.dumps(j))
    fresh_memos()  # as in a new process: no record, derived value or description in memory
    assert not np.any(R.record(load_model(path), "nonlinear").loop.J)  # the same key reads the disk
    # the model file changed: another key, the poisoned record is not read
    changed = text.replace("A_H = 1.865e-19 ", "A_H = 2.865e-19 ", 1)
    assert changed != text
    path.write_text(changed)
    fresh_memos()  # as in a new process: no record, derived value or description in memory
    m2 = load_model(path)
    r2 = R.record(m2, "nonlinear")
    assert np.any(r2.loop.J) and np.array_equal(r2.loop.J, describe(m2, "nonlinear").loop.J)
    # the same model file with other design code (a source file edited): not read either
    path.write_text(text)
    fresh_memos()  # as in a new process: no record, derived value or description in memory
    monkeypatch.setattr(R, "design_fingerprint", lambda: "edited design code")
    r3 = R.record(load_model(path), "nonlinear")
    assert np.array_equal(r3.loop.J, r1.loop.J)


def test_the_key_of_a_record_covers_what_decides_it(model):
    from afmgen.run.record import DEPENDENCIES, key_parts

    parts = key_parts(model, "nonlinear")
    assert model.sha256 in parts and "nonlinear" in parts and model.name in parts
    assert key_parts(model, "nonlinear", "gap") != parts
    assert key_parts(_variant(model, "other"), "nonlinear") != parts
    assert set(DEPENDENCIES) >= {"casadi", "numpy", "scipy", "mpmath"}


def test_the_tables_precision_is_mpmaths():
    import mpmath

    from afmgen.design import matfun

    assert matfun._PREC == mpmath.libmp.dps_to_prec(matfun._DPS)


def test_installed_versions_are_the_packages_own():
    import casadi
    import numpy

    from afmgen.cache import installed_version

    assert installed_version("casadi") == casadi.__version__
    assert installed_version("numpy") == numpy.__version__
    assert installed_version("no-such-package-here") == ""


@pytest.mark.parametrize("settle", [None, 3e-4])
def test_reference_breaks_are_the_sorted_unique_corners(settle):
    from afmgen.run import adaptive as ad

    rng = np.random.default_rng(11)
    for _ in range(50):
        period = rng.uniform(1e-4, 2e-3)
        t0, t1 = sorted(rng.uniform(0, 2e-2, 2))
        p = np.array([1e-8, period, 1e-9])
        if settle is None:
            q = period / 4
            want = np.unique(np.arange(np.floor(t0 / q), np.ceil(t1 / q) + 1) * q)
        else:
            q = period / 2
            k = np.arange(max(0, np.floor((t0 - settle) / q)), np.ceil((t1 - settle) / q) + 1)
            want = np.unique(settle + k * q)
        want = want[(want > t0) & (want < t1)]
        got = ad.reference_breaks(p, t0, t1, settle)
        assert got.dtype == want.dtype and np.array_equal(got, want)


def test_a_closed_loop_fmu_never_designs_the_firmware(model, tmp_path, monkeypatch):
    import afmgen.design.firmware as S
    from afmgen.design.description import describe
    from afmgen.fmu import export

    def refuse(*_a, **_k):
        raise AssertionError("the firmware's sampled-data design was computed")

    for name in ("firmware_design", "internal", "discretise", "maps"):
        monkeypatch.setattr(S, name, refuse)
    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path))
    d = describe(_variant(model, "closed-loop fmu, no firmware"), "nonlinear")
    fmu = export(d, "closed-loop")
    assert fmu.data[:2] == b"PK" and "nonlinear_sim.c" in fmu.sources
    assert "firmware" not in d.__dict__ and "_json" not in d.__dict__ and "sha256" not in d.__dict__


def test_compiler_identity_is_asked_again_when_the_compiler_changes(tmp_path, monkeypatch):
    """The cached compiler identity is the compiler's answer, and a changed compiler binary
    (here a script standing in for cc, rewritten) is asked again, never read stale."""
    import os

    from afmgen.run import build

    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path / "cache"))
    cc = tmp_path / "fakecc"
    cc.write_text("#!/bin/sh\necho fakecc 1.0\n")
    cc.chmod(0o755)
    first = build._compiler_identity(str(cc))
    assert "fakecc 1.0" in first and first == build._compiler_identity(str(cc))
    cc.write_text("#!/bin/sh\necho fakecc 2.0, upgraded\n")
    os.utime(cc, ns=(cc.stat().st_atime_ns, cc.stat().st_mtime_ns + 10**9))
    assert "fakecc 2.0" in build._compiler_identity(str(cc))
