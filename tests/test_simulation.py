"""Closed-loop runs of the generated C loop, checked against independent computations."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afmgen.run import runtime
from afmgen.design import describe
from afmgen.run.build import ensure_built
from afmgen.errors import SimulationFault
from afmgen.physics.model import axes_from_model, initial_state
from afmgen.run.numpy_loop import closed_loop, rk4
from afmgen.run.runtime import reference_parameters, simulate, simulator


def test_initial_state_from_table_3_2(model):
    """x_p = x_t + z_1/K_t, v_p = v_t + z_2/(eps K_t): 3e-9 + 1e-8/100 m."""
    x0 = initial_state(model)
    assert np.allclose(x0[0:3], 3e-9)
    assert np.allclose(x0[6:9], 3e-9 + 1e-10, rtol=1e-14)
    assert np.all(x0[3:6] == 0) and np.all(x0[9:12] == 0)


def test_nonlinear_regulation_converges_by_2ms(model):
    res = simulate(model, "nonlinear", t_end=2e-3, dt=1e-9, record_every=1000)
    assert res.t[-1] == pytest.approx(2e-3)
    assert np.all(np.abs(res.x_t[-1]) < 1e-12)


@pytest.mark.parametrize("scenario", ["linear", "pd"])
def test_other_controllers_converge(model, scenario):
    res = simulate(model, scenario, t_end=3e-3, dt=1e-9, record_every=1000)
    assert np.all(np.abs(res.x_t[-1]) < 1e-12)


@pytest.mark.parametrize("scenario,reference", [("nonlinear", "zero"), ("linear", "raster"), ("pd", "raster")])
def test_c_loop_matches_numpy_rk4(model, scenario, reference):
    """The generated RK4 loop and a numpy RK4 of the same equations agree over 3000 steps."""
    p_ref = reference_parameters(model, reference)
    x0 = initial_state(model)
    want = rk4(closed_loop(model, scenario, p_ref), x0, 0.0, 1e-9, 3000)
    sim, _ = simulator(model, scenario)
    got = sim.run(x0, 0, 1e-9, 3000, 3000, "rk4", p_ref)["x_final"]
    scale = np.repeat(np.max(np.abs(want.reshape(4, 3)), axis=1), 3)
    assert np.max(np.abs(got - want) / scale) < 1e-11


def test_integrators_converge_at_their_order(model):
    """Halving dt shrinks the error against a fine dopri5 run by ~2^order."""
    sim, _ = simulator(model, "nonlinear")
    x0 = initial_state(model)
    T = 2e-7  # euler is stable for dt < 2/8.4e7 s
    ref = sim.run(x0, 0, T / 4096, 4096, 4096, "dopri5")["x_final"]
    for name, order in (("euler", 1), ("heun", 2), ("rk4", 4)):
        errs = []
        for n in (64, 128):
            x = sim.run(x0, 0, T / n, n, n, name)["x_final"]
            errs.append(np.max(np.abs(x[0:3] - ref[0:3])))
        assert np.log2(errs[0] / errs[1]) == pytest.approx(order, abs=0.35), name


def test_decimation_and_chunking(model, monkeypatch):
    """Rows = n_steps/k + 1; cutting the run into chunks changes nothing."""
    full = simulate(model, "nonlinear", t_end=1e-5, dt=1e-9, record_every=100)
    assert len(full.t) == 10_000 // 100 + 1
    assert np.allclose(np.diff(full.t), 1e-7)
    monkeypatch.setattr(runtime, "CHUNK_STEPS", 700)  # -> chunks of 700 steps
    chunked = simulate(model, "nonlinear", t_end=1e-5, dt=1e-9, record_every=100)
    assert np.array_equal(chunked.t, full.t)
    assert np.array_equal(chunked.x, full.x)
    assert np.array_equal(chunked.u, full.u)


def test_npz_output(model, tmp_path):
    res = simulate(model, "linear", reference="raster", t_end=2e-5, dt=1e-9, record_every=50, integrator="rk4")
    out = tmp_path / "run.npz"
    runtime.write_npz(res, out)
    data = np.load(out)
    n = len(res.t)
    assert data["t"].shape == (n,)
    for k in ("x_t", "v_t", "x_p", "v_p", "u"):
        assert data[k].shape == (n, 3)
    assert data["f_ts"].shape == (n,)
    meta = json.loads(str(data["meta"]))
    assert meta["scenario"] == "linear" and meta["integrator"] == "rk4" and meta["dt"] == 1e-9
    assert meta["model_sha256"] == model.sha256 and len(meta["code_sha256"]) == 64
    # f_ts is (2.4) at the recorded tip height
    _, tip = axes_from_model(model.plant)
    from afmgen.physics.model import f_ts

    assert np.allclose(data["f_ts"], f_ts(data["x_t"][:, 2], tip), rtol=1e-12)


def test_fault_at_the_initial_state(model):
    """A tip started inside the contact gap is refused before the first step."""
    x0 = initial_state(model)
    x0[2] = -1.6e-9  # gap 0.1 nm, below simulation.contact_gap (0.2 nm)
    with pytest.raises(SimulationFault) as info:
        simulate(model, "nonlinear", t_end=1e-5, dt=1e-11, record_every=10, x0=x0)
    assert "jump-to-contact" in str(info.value) and "at t = 0 s (step 0)" in str(info.value)
    assert info.value.result.meta["truncated"] is True
    assert len(info.value.result.t) == 0


def test_jump_to_contact_mid_run_keeps_rows(model):
    """A tip thrown at the sample (5 m/s from 1 nm above z_b; the repulsion stops it only
    below 1.1 m/s) is stopped when the gap
    falls below simulation.contact_gap; the rows up to the fault are finite and kept,
    including the last good state."""
    x0 = initial_state(model)
    x0[2], x0[5], x0[11] = 1e-9, -5.0, -5.0
    with pytest.raises(SimulationFault) as info:
        simulate(model, "nonlinear", t_end=1e-6, dt=1e-12, record_every=50, x0=x0, integrator="rk4")
    res = info.value.result
    fault = res.meta["fault"]
    assert "jump-to-contact" in str(info.value)
    assert fault["step"] > 1 and fault["t"] == pytest.approx(fault["step"] * 1e-12)
    z_b = axes_from_model(model.plant)[1].z_b
    assert z_b + fault["state"][2] <= model.simulation.contact_gap
    assert len(res.t) >= 2 and np.all(np.isfinite(res.x))
    assert res.t[-1] == pytest.approx((fault["step"] - 1) * 1e-12)  # the last good state
    assert np.all(z_b + res.x[:, 2] > model.simulation.contact_gap)


def test_divergence_mid_run_is_a_fault(model):
    """Euler far above its stability bound blows up; the loop stops at the first bad step
    (the z axis crosses the surface first) and keeps the finite rows before it. The
    amplifier is unbounded here, as in the thesis: a 10 V range slows the growth."""
    from afmgen.modelfile import with_changes

    unbounded = with_changes(model, {("amplifier", "u_max"): float("inf")}, "unbounded amplifier")
    with pytest.raises(SimulationFault) as info:
        simulate(unbounded, "nonlinear", t_end=1e-4, dt=1e-7, integrator="euler", record_every=5, force=True)
    res = info.value.result
    assert "jump-to-contact" in str(info.value)
    assert res.meta["fault"]["step"] > 3
    assert np.max(np.abs(res.meta["fault"]["state"][0:3])) > 10 * np.max(np.abs(res.x[0, 0:3]))
    assert len(res.t) >= 2 and np.all(np.isfinite(res.x))


def test_build_cache(model):
    a = ensure_built(describe(model, "pd"))
    b = ensure_built(describe(model, "pd"))
    assert b.cached and b.lib == a.lib and b.code_sha256 == a.code_sha256


def test_corrupted_cache_entry_is_rebuilt(model, tmp_path, monkeypatch):
    # a private cache: this process must not have the library mapped while we damage it
    monkeypatch.setenv("AFMGEN_CACHE_DIR", str(tmp_path))
    a = ensure_built(describe(model, "linear"))
    assert not a.cached
    a.lib.write_bytes(b"not a library")
    b = ensure_built(describe(model, "linear"))
    assert not b.cached
    assert b.lib.read_bytes() != b"not a library"


def test_concurrent_builds_agree(model, tmp_path):
    """Two processes building the same scenario into an empty cache get the same library:
    one compiles it, the other waits on the entry's lock and reads it (afmgen.cache)."""
    code = (
        "from afmgen.modelfile import load_model; from afmgen.design import describe; from afmgen.run.build import ensure_built;"
        "b = ensure_built(describe(load_model(), 'pd')); print(b.code_sha256, b.lib, b.cached)"
    )
    env = {"AFMGEN_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"}
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300)[0].strip() for p in procs]
    assert all(p.returncode == 0 for p in procs)
    shas, libs, cached = zip(*(o.split() for o in outs))
    assert shas[0] == shas[1] and len(shas[0]) == 64 and libs[0] == libs[1]
    assert sorted(cached) == ["False", "True"]  # one compiled, the other waited and reused it
    entry = Path(libs[0]).parent
    assert entry.parent == tmp_path and entry.with_name(entry.name + ".lock").is_file()  # afmgen.cache's entry lock
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no half-built folder left


def test_unstable_step_is_refused(model):
    """Euler at 1e-7 s is refused. Euler's bound is min 2|Re l|/|l|^2 over the eigenvalues l;
    the lightly damped z-axis cantilever mode l = -1.159e5 +- 6.146e6 j (docs/design.md)
    sets it at 6.135e-9 s."""
    from afmgen.errors import InputError

    with pytest.raises(InputError) as info:
        simulate(model, "nonlinear", t_end=1e-4, dt=1e-7, integrator="euler")
    msg = str(info.value)
    assert msg.startswith("--dt: 1e-07 s is beyond the stability bound of euler") and "--force" in msg
    h = float(msg.split("largest stable step ")[1].split(" s")[0])
    lam = complex(-1.159e5, 6.146e6)
    assert h == pytest.approx(2 * abs(lam.real) / abs(lam) ** 2, rel=2e-3)
