"""Metrics and sweep code of afmgen.analysis on small cases (no pictures' pixels)."""

import numpy as np
import pytest

from afmgen import analysis as A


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
    """For a synthetic run e(t) = e0 exp(-t/tau), z = 0, u = 0, the running cost is
    e0'W e0 exp(-2t/tau), whose integral is e0'W e0 tau/2."""
    from afmgen.design import design
    from afmgen.runtime import Result

    tau = 1e-5
    t = np.linspace(0, 40 * tau, 200_001)
    e0 = np.array([3e-9, 2e-9, 1e-9, 0, 0, 0])
    x = np.zeros((t.size, 12))
    x[:, 0:3] = np.outer(np.exp(-t / tau), e0[0:3])
    x[:, 6:9] = x[:, 0:3]  # z_1 = 0
    res = Result(t=t, x=x, u=np.zeros((t.size, 3)), f_ts=np.zeros(t.size), ref=np.zeros((t.size, 6)))
    J, V = A.composite_cost(model, res)
    m = design(model.values, "nonlinear").matrices
    W = 0.25 * m["P_s"] @ m["B0"] @ np.linalg.solve(m["R0"], m["B0"].T) @ m["P_s"]
    assert J == pytest.approx(e0 @ W @ e0 * tau / 2, rel=1e-6)
    assert V == pytest.approx(e0 @ m["P_s"] @ e0, rel=1e-12)


def test_region_of_attraction_classifies_a_small_grid(model):
    """Two heights: 3 nm (Table 3.2) converges, a 0.12 nm gap is a fault, for both controllers."""
    roa = A.region_of_attraction(model, heights_nm=(-1.58, 3.0), laterals_nm=(0.0,), t_end=3e-4)
    for c in ("linear", "nonlinear"):
        assert roa["grid"][(c, 3.0, 0.0)] == "converged"
        assert roa["grid"][(c, -1.58, 0.0)] in ("contact", "diverged")
        assert roa["boundary"][c]["failing_heights_nm"] == [-1.58]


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
    from afmgen.runtime import simulate

    a = simulate(model, "nonlinear", t_end=1e-5, record_every=100)
    b = simulate(model, "nonlinear", t_end=1e-5, record_every=50)
    assert np.all(A.trajectory_distance(a, b) == 0)
