"""Symbolic identities (sympy) between the thesis' forms of the model."""

import sympy as sp

from afmgen.physics.model import a2, blocks, f_ts, plant_rhs, sp_rhs, vibration_rhs
from afmgen.physics.symbolic import axis_symbols, mat, slow_reduction, tip_symbols


def test_vibration_form_equals_plant():
    """(2.3) is (2.2) after x_1 = x_t, x_2 = v_t, z_1 = K_t(x_p - x_t), zbar_2 = dz_1/dt."""
    ax = axis_symbols()
    x_t, v_t, x_p, v_p, u, F = sp.symbols("x_t v_t x_p v_p u F")
    dx_t, dv_t, dx_p, dv_p = plant_rhs(ax, x_t, v_t, x_p, v_p, u, F)
    z1, zbar2 = ax.k_t * (x_p - x_t), ax.k_t * (v_p - v_t)
    lhs = [dx_t, dv_t, ax.k_t * (dx_p - dx_t), ax.k_t * (dv_p - dv_t)]
    rhs = vibration_rhs(ax, x_t, v_t, z1, zbar2, u, F)
    for a, b in zip(lhs, rhs):
        assert sp.simplify(a - b) == 0


def test_sp_form_equals_vibration_form():
    """(2.11) is (2.3) with K_t = K_t*/eps^2 and z_2 = eps zbar_2 (error coordinates, zero reference)."""
    ax = axis_symbols()
    e1, e2, z1, zbar2, u, F = sp.symbols("e_1 e_2 z_1 zbar_2 u F")
    d = vibration_rhs(ax, e1, e2, z1, zbar2, u, F)
    s = sp_rhs(ax, e1, e2, z1, ax.eps * zbar2, u, F)
    expected = [d[0], d[1], ax.eps * d[2], ax.eps * (ax.eps * d[3])]
    for a, b in zip(s, expected):
        assert sp.simplify(a - b) == 0


def test_printed_slow_subsystem_follows_from_reduction():
    """Solving (4.2) for z_s and substituting into (4.1) gives the printed a_0 and B_0 of (4.4)."""
    ax = axis_symbols()
    z_s, a0, B0, (e1, e2, F, u) = slow_reduction(ax)
    M = ax.m_p + ax.m_t
    printed_a0 = sp.Matrix([e2, (-ax.k_p * e1 - (ax.c_p + ax.c_t) * e2 + F) / M])
    printed_B0 = sp.Matrix([0, ax.T / M])
    assert sp.simplify(a0 - printed_a0) == sp.zeros(2, 1)
    assert sp.simplify(B0 - printed_B0) == sp.zeros(2, 1)
    # and z_s is (4.3): -A_2s^-1 (a_2 + B_2 u_s)
    b = blocks(ax)
    z_s43 = -mat(b["A22s"]).inv() * (sp.Matrix(a2(ax, e1, e2, F)) + mat(b["B2"]) * u)
    assert sp.simplify(z_s - z_s43) == sp.zeros(2, 1)


def test_linear_blocks_reduce_to_printed_A0_B0():
    """(3.10): A_11 - A_12 A_22s^-1 A_21 and B_1 - A_12 A_22s^-1 B_2 as printed."""
    ax = axis_symbols()
    b = {k: mat(v) for k, v in blocks(ax).items()}
    A0 = sp.simplify(b["A11"] - b["A12"] * b["A22s"].inv() * b["A21"])
    B0 = sp.simplify(b["B1"] - b["A12"] * b["A22s"].inv() * b["B2"])
    M = ax.m_p + ax.m_t
    assert sp.simplify(A0 - sp.Matrix([[0, 1], [-ax.k_p / M, -(ax.c_p + ax.c_t) / M]])) == sp.zeros(2, 2)
    assert sp.simplify(B0 - sp.Matrix([0, ax.T / M])) == sp.zeros(2, 1)


def test_z_b_solves_force_equilibrium():
    """z_b = (R_H/(30 A_H))^(1/6) is the positive root of f_ts = 0 (2.4); 1.7019e-9 m for Table 3.1."""
    tip = tip_symbols()
    g = sp.symbols("g", positive=True)
    roots = sp.solve(sp.Eq(f_ts(g, tip, z_b=0), 0), g)
    assert len(roots) == 1
    assert sp.simplify(roots[0] ** 6 - tip.R_H / (30 * tip.A_H)) == 0
    num = {tip.R_H: sp.Float("1.3596e-70", 30), tip.A_H: sp.Float("1.865e-19", 30)}
    assert abs(float(roots[0].subs(num)) - 1.7019e-9) < 5e-14


def test_composite_law_forms():
    """u_s + u_f(z - z_s) with z_s of (3.9) is G_1 e + G_2 z with
    G_1 = (I + G_2 A_22s^-1 B_2) G_0 + G_2 A_22s^-1 A_21; the printed (3.26) G_1 differs
    in the sign of the B_2 term and uses A_22 for A_22s."""
    ax = axis_symbols()
    b = {k: mat(v) for k, v in blocks(ax).items()}
    g01, g02, g21, g22 = sp.symbols("g_01 g_02 g_21 g_22")
    e = sp.Matrix(sp.symbols("e_1 e_2"))
    z = sp.Matrix(sp.symbols("z_1 z_2"))
    G0, G2 = sp.Matrix([[g01, g02]]), sp.Matrix([[g21, g22]])
    iA = b["A22s"].inv()
    u_s = G0 * e
    z_s = -iA * (b["A21"] * e + b["B2"] * u_s)  # (3.9)
    u = u_s + G2 * (z - z_s)
    G1 = (sp.eye(1) + G2 * iA * b["B2"]) * G0 + G2 * iA * b["A21"]
    assert sp.expand(u - (G1 * e + G2 * z)) == sp.zeros(1, 1)
    G1_printed = (sp.eye(1) - G2 * b["A22"].inv() * b["B2"]) * G0 + G2 * b["A22"].inv() * b["A21"]
    assert sp.simplify(G1_printed - G1) != sp.zeros(1, 2)


def test_fast_subsystem_is_4_12_at_eps_zero():
    """eps dz_f/dt = A_2 z_f + B_2 u_f + (A_2 - A_2s) z_s with e frozen; the remainder is O(eps)."""
    from afmgen.physics.symbolic import fast_subsystem

    ax = axis_symbols()
    z_s, *_ = slow_reduction(ax)
    _, _, _, remainder = fast_subsystem(ax)
    b = blocks(ax)
    assert sp.simplify(remainder - (mat(b["A22"]) - mat(b["A22s"])) * z_s) == sp.zeros(2, 1)
    assert sp.simplify(remainder.subs(ax.eps, 0)) == sp.zeros(2, 1)
    assert remainder != sp.zeros(2, 1)  # not identically zero for eps > 0
