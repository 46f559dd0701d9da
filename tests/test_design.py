"""Design numbers: Appendix B blocks, residuals, gains checked by second methods."""

import mpmath as mp
import numpy as np
import pytest
import scipy.linalg as sla

from afmgen.design import laws as D
from afmgen.design import linalg
from afmgen.design.linalg import lyap
from afmgen.errors import InputError
from afmgen.physics.model import axes_from_model, stacked_blocks


def test_controllability_blocks_match_B4(model):
    """[B_2, A_2 B_2, ..., A_2^5 B_2] (4.17): rank 6, entries of (B.4) to 3 digits."""
    b = stacked_blocks(axes_from_model(model.plant)[0])
    A2, B2 = b["A22"], b["B2"]
    blocks = [np.linalg.matrix_power(A2, k) @ B2 for k in range(6)]
    # (B.4) prints the z_2-row entry of each block's x column (row 3 of 6)
    entries = [blk[3, 0] for blk in blocks]
    printed = [2.67e3, -1.07e7, -1.33e15, 1.07e19, 6.67e26, -8.00e30]
    for got, want in zip(entries, printed):
        assert got == pytest.approx(want, rel=5e-3)
    C = np.hstack(blocks)
    # rank with column scaling (entries span 27 decades)
    Cs = C / np.linalg.norm(C, axis=0)
    assert np.linalg.matrix_rank(Cs) == 6


@pytest.mark.parametrize("controller", ["linear", "nonlinear", "pd"])
def test_residuals(model, controller):
    d = D.design(model, controller)
    assert d.residuals
    for name, r in d.residuals.items():
        assert r <= 1e-9, name


def test_fast_riccati_gain_against_closed_form(model):
    """(3.25) per axis is a 2x2 CARE with B = [0; b]: P_22 solves a quadratic in closed form.

    With A = [[0, 1], [-a, -c]], Q = diag(q1, q2), R = r: p12 = (-a + sqrt(a^2 + q1 b^2/r)) r/b^2
    and p22 = (-c + sqrt(c^2 + (2 p12 + q2) b^2 / r)) r / b^2, so G_2 = -b [p12, p22] / r.
    """
    d = D.design(model, "linear")
    sec = model.weights["linear"]
    ax = axes_from_model(model.plant)[0][0]
    a = (ax.k_t_star * ax.m_p / ax.m_t + ax.k_t_star + ax.eps**2 * ax.k_p) / ax.m_p
    c = ax.eps * ax.c_p / ax.m_p
    b, r = ax.b_2, sec.r[0]
    q1, q2 = sec.q_z1 ** 2, sec.q_z2 ** 2
    # sqrt(a^2 + x) - a computed without cancellation
    x1 = q1 * b**2 / r
    p12 = x1 / (np.sqrt(a**2 + x1) + a) * r / b**2
    x2 = (2 * p12 + q2) * b**2 / r
    p22 = x2 / (np.sqrt(c**2 + x2) + c) * r / b**2
    G2 = d.matrices["G2"]
    assert G2[0, 0] == pytest.approx(-b * p12 / r, rel=1e-10)
    assert G2[0, 3] == pytest.approx(-b * p22 / r, rel=1e-10)


def test_lyapunov_Ps_against_scipy(model):
    d = D.design(model, "nonlinear")
    A0, Q_e = d.matrices["A0"], d.matrices["Q_e"]
    P_ref = sla.solve_continuous_lyapunov(A0.T, -Q_e)
    assert np.allclose(d.matrices["P_s"], P_ref, rtol=1e-8, atol=0)
    assert np.all(np.linalg.eigvalsh(d.matrices["P_s"]) > 0)


def _lin_cost(A, B, K, Q, R, x0):
    """x0' W x0 with (A+BK)'W + W(A+BK) + Q + K'RK = 0 (a second method: no Riccati)."""
    Ac = A + B @ K
    W = lyap(Ac, Q + K.T @ R @ K)  # to the last digit (extended precision)
    return float(x0 @ W @ x0)


def _kronecker_lyap(Ac: np.ndarray, C: np.ndarray) -> mp.matrix:
    """X with Ac' X + X Ac + C = 0 through the n^2 x n^2 Kronecker form, LU in mpmath
    (exact up to the working precision; a second method, no refinement in double)."""
    n = Ac.shape[0]
    M = mp.zeros(n * n, n * n)
    for i in range(n):
        for j in range(n):
            for k in range(n):
                M[i * n + j, k * n + j] += Ac[k, i]
                M[i * n + j, i * n + k] += Ac[k, j]
    x = mp.lu_solve(M, mp.matrix([-C[i, j] for i in range(n) for j in range(n)]))
    return mp.matrix([[(x[i * n + j] + x[j * n + i]) / 2 for j in range(n)] for i in range(n)])


def _design_lyapunov_equations(model):
    """(Ac, C) of design Lyapunov equations: (4.9), and the last Newton step of (4.16)
    and of one axis' PD tuning (a dense 4x4 block)."""
    n = D.design(model, "nonlinear").matrices
    b = stacked_blocks(axes_from_model(model.plant)[0])
    A2, B2 = b["A22"], b["B2"]
    K = -np.linalg.solve(n["R"], B2.T @ n["P_f"])
    eqs = {"(4.9)": (n["A0"], n["Q_e"]), "(4.16)": (A2 + B2 @ K, n["Q_z"] + K.T @ n["R"] @ K)}
    pd = D.design(model, "pd").matrices
    sec = model.weights[model.pd_weights]
    A, B = D.linearised_axis(axes_from_model(model.plant)[0][0])
    R = np.array([[sec.r[0]]])
    K = -np.linalg.solve(R, B.T @ pd["P_x"])
    eqs["PD x"] = (A + B @ K, np.diag([sec.q_e1, sec.q_e2, sec.q_z1, sec.q_z2]) + K.T @ R @ K)
    return eqs


def test_lyapunov_refinement_against_exact_kronecker_solve(model, monkeypatch):
    """linalg's Lyapunov solve (iterative refinement with double corrections, per axis
    block) on design equations whose entries span 9 to 17 decades: every entry within 1e-40 of
    the exact Kronecker solve in mpmath, the zeros between the axes exact, and so the
    same doubles. The refinement must be the path taken, not the exact fallback."""

    def no_fallback(Ac, C):
        raise AssertionError("the refinement fell back to the exact solve")

    monkeypatch.setattr(linalg, "_lyap_kron", no_fallback)
    for name, (Ac, C) in _design_lyapunov_equations(model).items():
        with mp.workdps(linalg._DPS):
            X = linalg._lyap_mp(mp.matrix(Ac.tolist()), mp.matrix(C.tolist()))
            ref = _kronecker_lyap(Ac, C)
            n = Ac.shape[0]
            for i in range(n):
                for j in range(n):
                    if ref[i, j] == 0:
                        assert X[i, j] == 0, (name, i, j)
                    else:
                        assert abs(X[i, j] - ref[i, j]) <= mp.mpf(10) ** -40 * abs(ref[i, j]), (name, i, j)
            assert np.array_equal(linalg._to_np(X), linalg._to_np(ref)), name


def test_lyapunov_fallback_is_the_same_solution_and_reports_singular(model, monkeypatch):
    """Without enough refinement steps the exact solve takes over and returns the same
    doubles; an undamped axis (eigenvalues +-i w) still gets the singular-equation error."""
    eqs = _design_lyapunov_equations(model)
    fast = {name: lyap(Ac, C) for name, (Ac, C) in eqs.items()}
    monkeypatch.setattr(linalg, "_REFINE_STEPS", 1)
    for name, (Ac, C) in eqs.items():
        assert np.array_equal(lyap(Ac, C), fast[name]), name
    monkeypatch.undo()
    with pytest.raises(InputError, match="Lyapunov equation is singular"):
        lyap(np.array([[0.0, 1.0], [-1.6e9, 0.0]]), np.diag([1e15, 1e6]))


def test_pd_gains_are_optimal_for_their_cost(model):
    """No perturbation of the tuned PD gains lowers the linearised cost from Table 3.2."""
    d = D.design(model, "pd")
    sec = model.weights[model.pd_weights]
    ax = axes_from_model(model.plant)[0][0]
    A, B = D.linearised_axis(ax)
    Q = np.diag([sec.q_e1, sec.q_e2, sec.q_z1, sec.q_z2])
    R = np.array([[sec.r[0]]])
    K = np.array([[d.matrices[k][0, 0] for k in ("K_pe", "K_de", "K_pz", "K_dz")]])
    ini = model.initial
    x0 = np.array([ini.x_t[0], ini.v_t[0], ini.z_1[0], ini.z_2[0]])
    J0 = _lin_cost(A, B, K, Q, R, x0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        Kp = K * (1 + 1e-3 * rng.standard_normal(K.shape))
        assert _lin_cost(A, B, Kp, Q, R, x0) >= J0 * (1 - 1e-12)
    assert np.all(np.linalg.eigvals(A + B @ K).real < 0)


def test_composite_forms_differ_only_slightly(model):
    """The printed G_1 of (3.26) and the derived one agree to ~1e-8 here (G_2 A^-1 B_2 is tiny)
    but are not the same matrix."""
    d = D.design(model, "linear")
    G1d, G1p = d.matrices["G1_derived"], d.matrices["G1_printed"]
    assert not np.allclose(G1d, G1p, rtol=1e-12, atol=0)
    assert np.allclose(G1d, G1p, rtol=1e-7, atol=0)


def test_laws_equal_their_closed_forms(model):
    """The linear law built from its definitions is G_1 e + G_2 z (derived G_1), numerically."""
    d = D.design(model, "linear")
    rng = np.random.default_rng(2)
    for _ in range(5):
        e = rng.standard_normal(6) * np.array([1e-9] * 3 + [1e-3] * 3)
        z = rng.standard_normal(6) * 1e-8
        u = d.law(D.NUMPY_OPS, e, z, np.zeros(3))
        ref = d.matrices["G1_derived"] @ e + d.matrices["G2"] @ z
        assert np.allclose(u, ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(ref)))


def test_force_slope_at_equilibrium(model):
    """f_ts'(0) in closed form (docs/design.md quotes -5.67 N/m) against a central difference."""
    from afmgen.physics.model import f_ts

    _, tip = axes_from_model(model.plant)
    h = 1e-14
    fd = (f_ts(h, tip) - f_ts(-h, tip)) / (2 * h)
    assert D.fts_slope(tip) == pytest.approx(fd, rel=1e-5)
    assert D.fts_slope(tip) == pytest.approx(-5.675, abs=5e-3)
