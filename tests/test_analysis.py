"""Metrics and sweep code of afmgen.report.analysis on small cases (no pictures' pixels)."""

import numpy as np
import pytest

from afmgen.report import analysis as A


def test_settling_time_of_an_exponential():
    """e(t) = exp(-t/tau) leaves the 2 % band for good at tau ln 50."""
    tau = 1e-4
    t = np.linspace(0, 1e-3, 100_001)
    assert A.settling_time(t, np.exp(-t / tau)) == pytest.approx(tau * np.log(50), rel=1e-4)
    assert A.settling_time(t, np.zeros_like(t)) == 0.0
    assert A.settling_time(t, np.ones_like(t)) == float("inf")


def test_trapezoid_is_exact_on_lines():
    t = np.linspace(0, 2, 7)
    assert A.trapezoid(t, 3 * t + 1) == pytest.approx(8.0, rel=1e-15)


def test_composite_cost_against_a_closed_form(model):
    """Synthetic run: e(t) = e0 exp(-t/tau), constant z and u. The integral is
    e0'W e0 tau/2 (1 - exp(-2T/tau)) + T (z'Q_z z + u'R u), with W = 1/4 P_s B_0 R_0^-1 B_0' P_s
    written per axis as a sum of outer products of P_s's e_2 columns (B_0 acts on e_2 only)."""
    from afmgen.design.laws import design
    from afmgen.physics.model import axes_from_model
    from afmgen.run.runtime import Result

    tau, T = 1e-5, 4e-4
    t = np.linspace(0, T, 400_001)
    e0 = np.array([3e-9, 2e-9, 1e-9, 0, 0, 0])
    z1 = np.array([1e-9, 2e-9, -1e-9])  # N
    u = np.array([0.1, -0.2, 0.3])  # V
    axes, _ = axes_from_model(model.plant)
    k_t = np.array([ax.k_t for ax in axes])
    x = np.zeros((t.size, 12))
    x[:, 0:3] = np.outer(np.exp(-t / tau), e0[0:3])
    x[:, 6:9] = x[:, 0:3] + z1 / k_t  # z_1 = K_t (x_p - x_t), z_2 = 0
    res = Result(t=t, x=x, u=np.tile(u, (t.size, 1)), f_ts=np.zeros(t.size), ref=np.zeros((t.size, 6)))
    J, V = A.composite_cost(model, res)
    m = design(model, "nonlinear").matrices
    P = m["P_s"]
    W = sum(0.25 * (ax.T / (ax.m_p + ax.m_t)) ** 2 / m["R0"][i, i] * np.outer(P[:, 3 + i], P[:, 3 + i]) for i, ax in enumerate(axes))
    want = e0 @ W @ e0 * tau / 2 * (1 - np.exp(-2 * T / tau)) + T * (m["Q_z"][0, 0] * z1 @ z1 + u @ m["R"] @ u)
    assert J == pytest.approx(want, rel=1e-6)
    assert V == pytest.approx(e0 @ P @ e0, rel=1e-12)


def test_region_of_attraction_classifies_a_small_grid(model):
    """3 nm (Table 3.2) converges for both; a 0.12 nm gap is inside contact_gap for both;
    at x_tz,0 = -1.45 nm (0.25 nm gap) the linear controller has not settled after 1 ms
    while the nonlinear one has. The default integrator is error-controlled, so no run is
    repeated at a smaller step (a fixed rk4 step of 1 ns faulted both there)."""
    roa = A.region_of_attraction(model, heights_nm=(-1.58, -1.45, 3.0), laterals_nm=(0.0,), t_end=1e-3)
    grid, refined = roa["grid"], roa["refined"]
    for c in ("linear", "nonlinear"):
        assert grid[(c, 3.0, 0.0)] == "converged"
        assert grid[(c, -1.58, 0.0)] == "contact"
    assert grid[("nonlinear", -1.45, 0.0)] == "converged"
    assert refined == {}
    assert grid[("linear", -1.45, 0.0)] == "not converged"
    assert roa["boundary"]["linear_only_fails_nm"] == [-1.45]


def test_epsilon_sweep_small(model):
    sweep = A.epsilon_sweep(model, t_end=1e-4, epsilons=(0.1, 0.01))
    rows = {(r["controller"], r["epsilon"]): r for r in sweep["table"]}
    assert set(rows) == {("linear", 0.1), ("nonlinear", 0.1), ("linear", 0.01), ("nonlinear", 0.01)}
    for r in rows.values():
        assert r["error"] is None and len(r["settling_s"]) == 3
    # K_t = K_t*/eps^2 grows 100x from eps 0.1 to 0.01: the linear loop's RK4 bound falls to
    # 1.04e-9 s, so the sweep steps at half of it
    assert rows[("linear", 0.01)]["dt"] == pytest.approx(5.2e-10)
    assert rows[("linear", 0.1)]["dt"] == 1e-9
    assert rows[("nonlinear", 0.1)]["J_c"] > 0 and rows[("nonlinear", 0.1)]["V_s"] > 0


def test_trajectory_distance_on_common_times(model):
    from afmgen.run.runtime import simulate

    a = simulate(model, "nonlinear", t_end=1e-5, record_every=100, integrator="rk4")  # the same steps
    b = simulate(model, "nonlinear", t_end=1e-5, record_every=50, integrator="rk4")
    assert np.all(A.trajectory_distance(a, b) == 0)


def test_the_cascade_is_run_again_at_half_and_a_quarter_of_its_step(model):
    """cascaded-ehgo has no error control (rk4 at 2e-9 s): its ladder is three real runs, at
    2e-9, 1e-9 and 5e-10 s, recorded at the same times; the spread of its trajectory is computed
    from them, and over the first 100 µs (the saturated peaking transient) it is far from the
    fourth-order convergence of a smooth solution: halving the step changes x_t,z by more than
    5 % of its peak, twice."""
    from afmgen.report.document import with_spread
    from afmgen.run.runtime import simulate

    assert A.fixed_step(model, "cascaded-ehgo") and not A.fixed_step(model, "nonlinear")
    runs = A.step_ladder(model, "cascaded-ehgo", "zero", 1e-4, 50)
    assert A.ladder_steps(runs) == [2e-9, 1e-9, 5e-10]
    half = simulate(model, "cascaded-ehgo", t_end=1e-4, dt=1e-9, record_every=100, integrator="rk4")
    assert np.array_equal(half.x, runs[1].x) and np.array_equal(half.t, runs[1].t)
    assert np.allclose(runs[0].t, runs[2].t, rtol=0, atol=1e-15) and not np.array_equal(runs[0].x, runs[1].x)
    peak = np.abs(runs[2].x_t).max(axis=0)
    want = [np.abs(a.x_t - b.x_t).max(axis=0) / peak for a, b in zip(runs, runs[1:])]
    got = A.ladder_trajectory_spread(runs)
    for g, w in zip(got, want):
        assert np.allclose(g, w, rtol=1e-12, atol=0)
    assert got[0][2] > 0.05 and got[1][2] > 0.05
    # a number with its spread: the peak |e_1| of each run, the largest difference from the first
    peaks = [np.array(r.meta["peak_abs_e1"]) for r in runs]
    assert np.array_equal(A.spread(peaks), np.maximum(np.abs(peaks[1] - peaks[0]), np.abs(peaks[2] - peaks[0])))
    assert A.spread(peaks)[2] > 0
    text = with_spread(peaks, 1e9, "nm", runs)
    d = A.spread(peaks) * 1e9
    assert text == ("/".join(f"{v:.3g}" for v in peaks[0] * 1e9) + " nm (± " + "/".join(f"{v:.2g}" for v in d)
                    + " nm over dt = 2e-09/1e-09/5e-10 s)")


def test_spread_of_numbers_that_may_be_infinite():
    """Not settled (inf) in every run: no spread; in some runs only: an infinite one."""
    v = [[1.0, np.inf, np.inf, 2.0], [1.5, np.inf, 3.0, 2.0], [0.75, np.inf, np.inf, 2.0]]
    assert list(A.spread(v)) == [0.5, 0.0, np.inf, 0.0]
