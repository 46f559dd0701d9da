"""sympy views of the model: symbols, the slow reduction solved symbolically, proofs.

The expressions come from the same functions as the generated code (``afmgen.physics.model``),
evaluated on sympy symbols instead of CasADi SX.
"""

from __future__ import annotations

import sympy as sp

from afmgen.physics.model import Axis, Tip, a1, a2, blocks


def axis_symbols() -> Axis:
    """One axis with positive symbols for every parameter (c_t, c_p nonnegative)."""
    m_t, m_p, k_ts, k_p, T, eps = sp.symbols("m_t m_p k_t^* k_p T epsilon", positive=True)
    c_t, c_p = sp.symbols("c_t c_p", nonnegative=True)
    return Axis(m_t=m_t, m_p=m_p, k_t_star=k_ts, k_p=k_p, c_t=c_t, c_p=c_p, T=T, eps=eps)


def tip_symbols() -> Tip:
    A_H, R_H, r_t = sp.symbols("A_H R_H r_t", positive=True)
    return Tip(A_H=A_H, R_H=R_H, r_t=r_t)


def z_b_exact(tip: Tip):
    """z_b = (R_H/(30 A_H))^(1/6) (Tip.z_b) with the exponent exact: on symbols, a closed
    form for which f_ts(0) simplifies to 0; on rationals, a number to evaluate at any
    precision."""
    return (tip.R_H / (30 * tip.A_H)) ** sp.Rational(1, 6)


def mat(nested) -> sp.Matrix:
    return sp.Matrix(nested)


def slow_reduction(ax: Axis | None = None):
    """Solve 0 = a_2(e_s) + A_2s z_s + B_2 u_s (4.2) for z_s and substitute into (4.1).

    Returns (z_s, a_0, B_0, symbols) with z_s (4.3) and e_s' = a_0(e_s) + B_0 u_s (4.4)
    as sympy matrices of one axis; symbols = (e1, e2, F, u).
    """
    ax = ax or axis_symbols()
    e1, e2, F, u = sp.symbols("e_1 e_2 F_ts u_s")
    zs1, zs2 = sp.symbols("z_s1 z_s2")
    b = blocks(ax)
    A2s, B2, A12 = mat(b["A22s"]), mat(b["B2"]), mat(b["A12"])
    zs = sp.Matrix([zs1, zs2])
    eq = sp.Matrix(a2(ax, e1, e2, F)) + A2s * zs + B2 * u  # (4.2)
    sol = sp.solve(list(eq), [zs1, zs2], dict=True)[0]
    z_s = sp.simplify(zs.subs(sol))
    rhs = sp.Matrix(a1(ax, e1, e2, F)) + A12 * z_s  # (4.1)
    rhs = sp.expand(rhs)
    B0 = sp.simplify(rhs.diff(u))
    a0 = sp.simplify(rhs - B0 * u)
    return z_s, a0, B0, (e1, e2, F, u)


def fast_subsystem(ax: Axis | None = None):
    """Fast subsystem (4.12)-(4.13) with the slow state frozen.

    With z_f = z - z_s(e) (4.13) and e fixed, eps dz_f/dt = a_2 + A_2 z + B_2 u of (2.11)
    becomes A_2 z_f + B_2 u_f + (A_2 - A_2s) z_s, using (4.2). Returns
    (eps_dzf, z_f, u_f, remainder) where remainder = (A_2 - A_2s) z_s vanishes at eps = 0,
    which is (4.12) in the stretched time tau = t/eps.
    """
    ax = ax or axis_symbols()
    z_s, _, _, (e1, e2, F, u_s) = slow_reduction(ax)
    zf = sp.Matrix(sp.symbols("z_f1 z_f2"))
    u_f = sp.symbols("u_f")
    b = blocks(ax)
    A2, B2 = mat(b["A22"]), mat(b["B2"])
    z = zf + z_s
    eps_dz = sp.Matrix(a2(ax, e1, e2, F)) + A2 * z + B2 * (u_s + u_f)  # (2.11), u = u_s + u_f
    remainder = sp.simplify(eps_dz - (A2 * zf + B2 * u_f))
    return eps_dz, zf, u_f, remainder
