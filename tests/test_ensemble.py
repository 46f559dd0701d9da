"""The ensemble loop (<p>_simulate_many): every trajectory equals its single run
(<p>_simulate, same x0, p, dt, integrator) bit for bit; a trajectory that faults stops
with its status and step and leaves the others unchanged; bad arguments are refused with
one-line InputErrors; the lane transform refuses a line it does not know."""

import numpy as np
import pytest

from afmgen.errors import CodegenError, InputError

DT, STEPS, EVERY = 1e-9, 3000, 500


@pytest.fixture(scope="module")
def single(model):
    from afmgen.run.runtime import simulator

    sim, _ = simulator(model, "nonlinear")
    opts = model.scenario("nonlinear").options
    limits = np.array([opts.contact_gap, opts.state_bound])
    return lambda x0, p, integrator="rk4": sim.run(x0, 0, DT, STEPS, EVERY, integrator, p, limits)


def _lanes(model):
    from afmgen.design.description import describe
    from afmgen.run.runtime import reference_parameters

    x0 = describe(model, "nonlinear").x0
    raster, zero = reference_parameters(model, "raster"), reference_parameters(model, "zero")
    x0s = np.tile(x0, (4, 1))
    x0s[1, 0] += 2e-9  # x_t,x
    x0s[2, 2] -= 3e-10  # x_t,z
    x0s[3, 6] += 1e-9  # x_p,x
    params = np.array([raster, zero, raster, zero])
    params[2, 6:9] = 0.5  # a narrow amplifier: its range counts
    return x0s, params


@pytest.mark.parametrize("integrator", ["rk4", "heun"])
def test_every_lane_equals_its_single_run_bit_for_bit(model, single, integrator):
    from afmgen.run.ensemble import simulate_many
    from afmgen.modelfile.facts import SimStatus

    x0s, params = _lanes(model)
    ens = simulate_many(model, "nonlinear", x0s=x0s, params=params, t_end=STEPS * DT, dt=DT, integrator=integrator,
                        record_every=EVERY)
    assert ens.t.shape == (STEPS // EVERY + 1,) and ens.x.shape == (4, len(ens.t), 12)
    for lane in range(4):
        out = single(x0s[lane], params[lane], integrator)
        assert ens.status[lane] is SimStatus.OK and ens.steps[lane] == out["steps"] == STEPS
        assert np.array_equal(ens.t, out["t"])
        for name in ("x", "u", "f_ts"):
            assert np.array_equal(getattr(ens, name)[lane], out[name]), (lane, name)
        assert np.array_equal(ens.x_final[lane], out["x_final"])
        for name in ("peak_abs_e1", "peak_abs_u", "amplifier_saturated_steps"):
            assert np.array_equal(getattr(ens, name)[lane], out[name]), (lane, name)
        assert ens.peak_abs_f_ts[lane] == out["peak_abs_f_ts"]
    # the lanes really differ: raster vs zero, and the narrow amplifier saturates
    assert not np.array_equal(ens.x_final[0], ens.x_final[1])
    assert ens.amplifier_saturated_steps[2].sum() > 0 and ens.amplifier_saturated_steps[0].sum() == 0


def test_a_faulting_lane_stops_and_the_others_are_unaffected(model, single):
    from afmgen.design.description import describe
    from afmgen.run.ensemble import simulate_many
    from afmgen.modelfile.facts import SimStatus

    x0s, params = _lanes(model)
    z_b = describe(model, "nonlinear").z_b
    x0s[1, 2] = -z_b  # in contact at the start
    bound = model.scenario("nonlinear").options.state_bound
    x0s[2, 6] = bound * (1 - 1e-4)
    x0s[2, 9] = 10.0  # v_p,x of 10 m/s outward: x_p,x crosses the state bound after about 10 steps
    ens = simulate_many(model, "nonlinear", x0s=x0s, params=params, t_end=STEPS * DT, dt=DT, integrator="rk4",
                        record_every=EVERY)
    assert ens.status[1] is SimStatus.CONTACT and ens.steps[1] == 0 and ens.fault_step[1] == 0
    assert np.array_equal(ens.x_final[1], x0s[1]) and np.isnan(ens.x[1]).all()
    assert ens.status[2] is SimStatus.DIVERGED and 0 < ens.steps[2] < 100 and ens.fault_step[2] == ens.steps[2] + 1
    from afmgen.run.runtime import simulator

    sim, _ = simulator(model, "nonlinear")
    opts = model.scenario("nonlinear").options
    out = sim.run(x0s[2], 0, DT, STEPS, EVERY, "rk4", params[2], np.array([opts.contact_gap, opts.state_bound]))
    assert out["status"] == SimStatus.DIVERGED and out["steps"] == ens.steps[2]
    assert np.array_equal(out["x_final"], ens.x_final[2])
    on_grid = np.arange(len(ens.t)) * EVERY <= ens.steps[2]
    assert np.array_equal(ens.x[2][on_grid], out["x"][: on_grid.sum()]) and np.isnan(ens.x[2][~on_grid]).all()
    for lane in (0, 3):
        ref = single(x0s[lane], params[lane])
        assert ens.status[lane] is SimStatus.OK
        assert np.array_equal(ens.x_final[lane], ref["x_final"]) and np.array_equal(ens.x[lane], ref["x"])


def test_chunks_do_not_change_the_result(model, monkeypatch):
    import afmgen.run.ensemble as ensemble

    x0s, params = _lanes(model)
    whole = ensemble.simulate_many(model, "nonlinear", x0s=x0s, params=params, t_end=STEPS * DT, dt=DT,
                                   record_every=EVERY)
    monkeypatch.setattr(ensemble, "CHUNK_STEPS", 1000)
    cut = ensemble.simulate_many(model, "nonlinear", x0s=x0s, params=params, t_end=STEPS * DT, dt=DT,
                                 record_every=EVERY)
    for name in ("x_final", "x", "u", "peak_abs_e1", "peak_abs_u", "amplifier_saturated_steps", "t"):
        assert np.array_equal(getattr(whole, name), getattr(cut, name)), name


@pytest.mark.parametrize("kwargs, message", [
    (dict(x0s=np.zeros((2, 11))), "x0s: must have shape (N, 12)"),
    (dict(params=np.zeros((2, 8))), "params: must have shape (N, 9)"),
    (dict(params="ramp", n=2), "params: must be an (N, 9) array or one of zero, raster, got 'ramp'"),
    (dict(n=0), "n: the number of trajectories must be >= 1, got 0"),
    (dict(x0s=np.zeros((0, 12))), "n: the number of trajectories must be >= 1, got 0"),
    (dict(), "n: give the number of trajectories"),
    (dict(x0s=np.zeros((2, 12)), n=3), "x0s, params, n: must agree on the number of trajectories, got x0s 2, n 3"),
    (dict(n=2, integrator="imex"), "--integrator: the ensemble runs the explicit methods euler, heun, rk4, dopri5"),
    (dict(n=2, record_every=0), "--record-every: must be None or an integer in [1, 2**62), got 0"),
    (dict(n=2, dt=-1e-9), "--dt: must be a finite number > 0 s, got -1e-09"),
])
def test_bad_inputs_are_refused(model, kwargs, message):
    from afmgen.run.ensemble import simulate_many

    with pytest.raises(InputError) as exc:
        simulate_many(model, "nonlinear", **{"t_end": 1e-7, **kwargs})
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


def test_lane_transform_refuses_an_unknown_construct():
    from afmgen.codegen.lanes import lane_kernel

    lines = ["  casadi_real a0, a1;", "  a0=arg[0]? arg[0][0] : 0;", "  a1=exp(a0);",
             "  if (res[0]!=0) res[0][0]=a1;", "  return 0;"]
    with pytest.raises(CodegenError, match=r"lanes: k: cannot rewrite 'a1=exp\(a0\);' \(unsupported expression\)"):
        lane_kernel("k", "k", lines, 1, 1)
    ok = lane_kernel("k", "k", [*lines[:2], "  a1=casadi_fmax(a0,a0);", *lines[3:]], 1, 1)
    assert ok.body == ("a0 = in0_0[l];", "a1 = lane_fmax(a0, a0);", "out0_0[l] = a1;")


def test_the_ensemble_target_can_be_chosen(monkeypatch):
    """AFMGEN_ENSEMBLE_MARCH picks the ensemble's -march (the 512-bit preference only for a
    native build), its vector width is reported, and a value the compiler refuses is a
    one-line BuildError naming the variable."""
    import platform

    from afmgen.errors import BuildError
    from afmgen.run import build

    if platform.machine() not in ("x86_64", "AMD64"):
        monkeypatch.setenv(build.ENSEMBLE_MARCH_ENV, "native")
        assert build.ensemble_vector_bits() in (128, 256, 512)
        return
    monkeypatch.setenv(build.ENSEMBLE_MARCH_ENV, "haswell")
    flags = build.ensemble_flags()
    assert "-march=haswell" in flags and build.ENSEMBLE_WIDE[0] not in flags and "-fno-trapping-math" in flags
    assert build.ensemble_vector_bits() == 256
    monkeypatch.setenv(build.ENSEMBLE_MARCH_ENV, "x86-64")
    assert build.ensemble_vector_bits() == 128
    monkeypatch.setenv(build.ENSEMBLE_MARCH_ENV, "no-such-cpu")
    with pytest.raises(BuildError, match=r"^AFMGEN_ENSEMBLE_MARCH: the compiler .* does not take -march=no-such-cpu$"):
        build.ensemble_flags()
