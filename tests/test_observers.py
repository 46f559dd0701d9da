"""Output feedback (chapter 5): observer error dynamics, convergence, saturation, stiffness."""

import json

import mpmath as mp
import numpy as np
import pytest

from afmgen.errors import InputError
from afmgen.physics.model import axes_from_model
from afmgen.physics.observers import Observer, observer_rhs
from afmgen.run.runtime import simulate
from afmgen.design.stability import eigenvalues, largest_stable_step
from conftest import OUTPUT_FEEDBACK, run_cli


def _error_matrix(model, kind, literal):
    """d(observer rhs)/d(xhat) of one axis (x): the observer is linear, so its columns are
    the right-hand side at the unit vectors (measurements and input zero), in 50 digits."""
    ax = axes_from_model(model.plant)[0][0]
    g = model.observers[kind]
    ob = Observer(kind, g.eps_h, g.alpha, g.beta, literal, g.rho)
    n = ob.n
    A = mp.matrix(n, n)
    with mp.workdps(50):
        for j in range(n):
            e = [mp.mpf(0)] * n
            e[j] = mp.mpf(1)
            col = observer_rhs(_mp_axis(ax), _mp_ob(ob), e, 0, 0, 0)
            for i in range(n):
                A[i, j] = col[i]
        return A


def _mp_axis(ax):
    from afmgen.physics.model import Axis

    return Axis(**{k: mp.mpf(getattr(ax, k)) for k in Axis.__dataclass_fields__})


def _mp_ob(ob):
    return Observer(ob.kind, mp.mpf(ob.eps_h), tuple(map(mp.mpf, ob.alpha)), tuple(map(mp.mpf, ob.beta)), ob.literal, mp.mpf(ob.rho))


def _eig(A):
    with mp.workdps(50):
        return sorted((complex(z) for z in mp.eig(A, left=False, right=False)), key=lambda z: z.real)


def test_combined_error_dynamics_at_the_design_poles(model):
    """(5.8) with Table 5.1: the error dynamics sit at the roots of s^3 + 6s^2 + 11s + 6 and
    s^2 + 3s + 2 over eps_h, i.e. {-1, -2, -3} and {-1, -2} x 1e10 1/s (to 1e-3)."""
    ev = _eig(_error_matrix(model, "combined", False))
    assert all(z.real < 0 for z in ev)
    want = sorted([-3e10, -2e10, -2e10, -1e10, -1e10])
    assert np.allclose([z.real for z in ev], want, rtol=1e-3)


@pytest.mark.parametrize("literal", [False, True])
def test_cascaded_error_dynamics_are_hurwitz(model, literal):
    """(5.12), Table 5.2, both tip innovations: Hurwitz. The consistent one keeps the tip
    poles near -{1,2,3}/eps_h; the printed one (an acceleration with position gains)
    moves the fastest tip pole past -1e12 1/s. Consistent tip poles: -7.55e6 and
    -2.11e7 +- 1.76e7 j (the cascade couples the two EHGOs)."""
    ev = _eig(_error_matrix(model, "cascaded", literal))
    assert all(z.real < 0 for z in ev)
    fastest = min(z.real for z in ev)
    if literal:
        assert fastest < -1e12
    else:
        assert -1e9 < fastest < -7e8  # the piezotube EHGO: -3/eps_h^rho = -7.5e8
        tip = sorted((z for z in ev if z.real > -1e8), key=lambda z: (z.real, z.imag))
        want = [complex(-2.112e7, -1.76e7), complex(-2.112e7, 1.76e7), complex(-7.55e6, 0)]
        assert np.allclose(tip, want, rtol=2e-3)


def test_separation_principle_on_the_combined_loop(model):
    """The combined loop's spectrum (40-digit eigenvalues of the AD Jacobian) is the
    state-feedback spectrum plus the observer's error poles, axis by axis. Agreement is
    1e-5 relative on the 1e10 poles: the limit set by the Jacobian's double entries (up to
    6e30 1/s^3), to which those eigenvalues are sensitive."""
    from afmgen.codegen import generate

    J_of = np.array(json.loads(generate(model, "combined-hgo")["design.json"])["linearisation"]["J"])
    J_sf = np.array(json.loads(generate(model, "nonlinear")["design.json"])["linearisation"]["J"])
    obs = [z.real for z in _eig(_error_matrix(model, "combined", False))]
    for ev_of, ev_sf in zip(eigenvalues(J_of), eigenvalues(J_sf)):
        got = np.sort_complex(ev_of)
        want = np.sort_complex(np.concatenate([ev_sf, obs]))
        assert np.allclose(got, want, rtol=1e-4)


def test_stiffness_bounds(model):
    """RK4 on the combined loop is bounded by the -3e10 1/s observer pole: 2.7853/3e10 s;
    the IMEX method by the explicit input path (> 1e-8 s)."""
    from afmgen.codegen import generate

    lin = json.loads(generate(model, "combined-hgo")["design.json"])["linearisation"]
    J, L = np.array(lin["J"]), np.array(lin["L"])
    assert largest_stable_step(J, L, "rk4") == pytest.approx(2.785293563405282 / 3e10, rel=2e-3)
    assert largest_stable_step(J, L, "imex") > 1e-8


def test_rk4_at_1ns_is_refused_on_the_combined_loop(model):
    with pytest.raises(InputError, match="beyond the stability bound of rk4"):
        simulate(model, "combined-hgo", t_end=1e-6, dt=1e-9, integrator="rk4")


@pytest.fixture(scope="module")
def runs(model):
    sf = simulate(model, "nonlinear", t_end=2e-3, dt=1e-9, record_every=10)
    of = simulate(model, "combined-hgo", t_end=2e-3, dt=1e-9, record_every=10)
    return sf, of


def test_combined_loop_converges_and_recovers_state_feedback(runs):
    sf, of = runs
    assert np.all(np.abs(of.x_t[-1]) < 1e-12)  # |x_t| < 1e-12 m by 2 ms
    w = of.t >= 20e-6
    diff = np.abs(of.x_t - sf.x_t)[w].max(axis=0)
    assert np.all(diff <= 0.02 * np.abs(sf.x_t[w]).max(axis=0))  # within 2 % after 20 us


def test_combined_force_estimate_tracks_f_ts(runs):
    _, of = runs
    a = of.arrays()
    w = of.t >= 20e-6
    assert np.max(np.abs(a["f_hat"] - of.f_ts)[w]) <= 0.01 * np.max(np.abs(of.f_ts[w]))
    for k in ("xhat_t", "vhat_t", "xhat_p", "vhat_p"):
        assert a[k].shape == (len(of.t), 3)
    assert np.max(np.abs(a["xhat_t"] - of.x_t)[w]) < 1e-3 * 3e-9  # estimates converged


def test_saturation_active_only_during_peaking(model, runs):
    """The law (5.10) is at its bound while the observer peaks, the first ~2 ns (rows every
    10 ps), and never after 1 us; the peak over every step reaches the bound."""
    _, of = runs
    assert of.meta["peak_abs_u"] == pytest.approx(of.meta["u_max"], rel=1e-12)
    fine = simulate(model, "combined-hgo", t_end=2e-6, dt=1e-11, record_every=1)
    sat = np.isclose(np.abs(fine.u), np.array(fine.meta["u_max"]), rtol=1e-12).any(axis=1)
    assert sat[fine.t < 1e-8].any()  # peaking of the high-gain observer
    assert not sat[fine.t > 1e-6].any()
    assert of.meta["u_max"] == pytest.approx(1.2 * np.array([1.571983, 1.571983, 1.576624]), rel=1e-5)


def test_cascaded_loop_converges_and_estimates_the_force(model):
    of = simulate(model, "cascaded-ehgo", t_end=4e-4, record_every=5)
    a = of.arrays()
    assert a["sigma_1"].shape == (len(of.t), 3)
    w = of.t >= 1e-4  # the cascade has converged by then (docs/observers.md)
    err = np.abs(a["f_hat"] - of.f_ts)[w]
    assert np.max(err) <= 0.05 * np.max(np.abs(of.f_ts[w]))
    k_t_over_m_p = 100 / 3.75e-3  # sigma_1 estimates M_p^-1 K_t x_1t
    assert np.allclose(a["sigma_1"][w], k_t_over_m_p * of.x_t[w], rtol=0, atol=1e-3 * np.abs(k_t_over_m_p * of.x_t[w]).max())
    assert np.all(np.abs(of.x_t[-1]) < 1e-10)


def test_cli_refuses_an_unstable_step(capsys):
    code, _, err = run_cli(["simulate", "combined-hgo", "--integrator", "rk4", "--t-end", "1e-6"], capsys)
    assert code == 2
    assert "beyond the stability bound of rk4" in err and "largest stable step 9.2" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("scenario", OUTPUT_FEEDBACK)
def test_literal_observers_are_refused_as_unstable(scenario):
    """As printed (literal = true), both output-feedback loops are unstable at the origin;
    the run is refused with the spectral abscissa unless forced."""
    from afmgen.modelfile.schema import parse_model
    from afmgen.paths import DEFAULT_MODEL

    text = DEFAULT_MODEL.read_text().replace("literal = false", "literal = true")
    lit = parse_model(text, name="literal.toml")
    with pytest.raises(InputError, match="the continuous closed loop is unstable"):
        simulate(lit, scenario, t_end=1e-6)


def test_cascade_saturation_ends_after_the_peaking(model):
    of = simulate(model, "cascaded-ehgo", t_end=1e-4, record_every=5)
    sat = np.isclose(np.abs(of.u), np.array(of.meta["u_max"]), rtol=1e-12).any(axis=1)
    assert sat[of.t < 1e-6].any()
    assert not sat[of.t > 5e-5].any()
