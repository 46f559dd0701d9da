"""The assumptions behind Theorems 4.2.1 and 4.2.2 (Appendices A and B), checked over a domain.

Each condition is built as sympy expressions from the same objects the code generator
uses: the per-axis blocks and a_1, a_2 of ``afmgen.physics.model`` and the solved matrices of the
nonlinear design (``afmgen.design.laws``), with the thesis' choices s = 0 and
p = 1/4 e'P_s B_0 R_0^-1 B_0'P_s e (A.1). Nothing is retyped from the thesis' expanded
forms (A.5)-(A.27); those are the same quantities multiplied out.

Conventions (docs/verify.md):
* dV_s/de_s = e'P_s, as the thesis writes it in (4.9)-(4.10) and (A.13); the gradient of
  V_s = e'P_s e is twice that. The true gradient is used for epsilon* (Theorem 4.2.2).
* psi(e) = ||W_e e||, psi_f(z_f) = ||W_z z_f|| with W = diag(1/half-widths of D): the
  norm of the box, so that metres and metres per second are not added raw. Vectors in
  e-space are measured with W_e, row vectors (dV_s/de, s) with the dual norm ||W_e^-1 .||.
* Every matrix of the design is block diagonal per axis and F_ts acts on z only, so each
  bound's best constant over the 3-axis box is the extreme of the per-axis constants (a
  ratio of sums lies between the extreme ratios of its terms; bilinear terms by
  Cauchy-Schwarz). The search is therefore per axis, in 2 (e) or 3 (e and the direction
  of z_f) dimensions; a test samples the full box to confirm.
* Bounds homogeneous in z_f depend on its direction only: z_f = W_z^-1 (cos th, sin th).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import mpmath as mp
import numpy as np
import scipy.optimize as so
import sympy as sp

from afmgen.modelfile.types import ModelFile
from afmgen.design.laws import design, slow_matrices
from afmgen.errors import InputError
from afmgen.physics.model import Axis, Tip, a1, a2, axes_from_model, blocks, f_ts, stacked_blocks
from afmgen.physics.symbolic import axis_symbols, slow_reduction, tip_symbols, z_b_exact

AXES = ("x", "y", "z")
TOL = 1e-9  # a sampled lower bound counts as positive when it exceeds TOL x the median |ratio| on its axis
E1, E2, TH, FTS = sp.symbols("e_1 e_2 theta F_ts", real=True)
GRID_E = 241  # points per dimension, e-space
GRID_EZ = (97, 97, 48)  # e_1, e_2, theta


# ---------------------------------------------------------------------------------------
# the domain


@dataclass(frozen=True)
class Domain:
    """Box D around the origin, per axis half-widths (SI): e_1 [m], e_2 [m/s], z_1 [N],
    z_2 [N/s]. ``source`` says where the widths came from."""

    e1: tuple[float, float, float]
    e2: tuple[float, float, float]
    z1: tuple[float, float, float]
    z2: tuple[float, float, float]
    source: str


def domain(model: ModelFile) -> Domain:
    """D from the model file's [verify] section, else sized from Table 3.2 (docs/verify.md):
    e_1: |x_t,0| (on z at most z_b - contact_gap, so that D stays clear of the sample),
    e_2: omega_s |e_1| with omega_s = sqrt(K_p/(M_p + M_t)) the slow natural frequency
    of (4.4), z_1: |z_1,0|, z_2: omega_f |z_1| with omega_f = sqrt(sigma_z1s), the fast
    natural frequency of (4.12) in the stretched time."""
    if model.verify is not None:
        s = model.verify
        return Domain(s.e_1, s.e_2, s.z_1, s.z_2, f"[verify] of {model.name}")
    axes, tip = axes_from_model(model.plant)
    ini, gap = model.initial, model.simulation.contact_gap
    e1, e2, z1, z2 = [], [], [], []
    for i, ax in enumerate(axes):
        w1 = abs(ini.x_t[i]) or tip.z_b / 2
        if i == 2:
            if gap >= tip.z_b:
                raise InputError(f"{model.name}: simulation.contact_gap: must be below z_b = {tip.z_b:.4g} m to size the "
                                 f"default domain of `afmgen verify`, got {gap!r} (or give a [verify] table)")
            w1 = min(w1, tip.z_b - gap)
        e1.append(w1)
        e2.append(np.sqrt(ax.k_p / (ax.m_p + ax.m_t)) * w1)
        wz = abs(ini.z_1[i]) or ax.k_t * w1
        z1.append(wz)
        s_z1s = -float(blocks(ax)["A22s"][1][0])
        z2.append(np.sqrt(s_z1s) * wz)
    return Domain(tuple(e1), tuple(e2), tuple(z1), tuple(z2), "Table 3.2 (default)")


# ---------------------------------------------------------------------------------------
# the conditions as sympy expressions, per axis


def _M(a) -> sp.Matrix:
    return sp.Matrix(np.asarray(a, dtype=float).tolist())


@dataclass
class AxisTerms:
    """sympy expressions of one axis, in e = (e_1, e_2), the z_f direction theta and the
    force symbol F_ts (``force`` is f_ts(e_1) (2.4) on z, 0 on x and y)."""

    axis: int
    terms: dict[str, sp.Expr]
    force: sp.Expr
    widths: tuple[float, float, float, float]
    has_force: bool = False  # F_ts acts on this axis (z)


def axis_terms(ax: Axis, tip: Tip, mats: dict[str, np.ndarray], a: int, widths, exact: bool = False) -> AxisTerms:
    """The terms of the conditions on axis ``a``. ``exact``: every number as the exact
    rational value of its double, so that quadratic forms keep their exact rank (used for
    the terms that are quadratic forms in e: all on x and y, where F_ts = 0, and those
    without F_ts on z)."""
    num = (lambda x: sp.Rational(float(x))) if exact else (lambda x: sp.Float(float(x)))  # noqa: E731
    idx = [a, 3 + a]
    blk = lambda k: sp.Matrix([[num(x) for x in row] for row in np.asarray(mats[k])[np.ix_(idx, idx)]])  # noqa: E731
    if exact:
        ax = Axis(**{k: num(getattr(ax, k)) for k in Axis.__dataclass_fields__})
    b = {k: sp.Matrix(val) for k, val in blocks(ax).items()}
    A1, A2s, B2 = b["A12"], b["A22s"], b["B2"]  # the thesis' A_1 is the model's A12
    P_s, P_f, Q_z = blk("P_s"), blk("P_f"), blk("Q_z")
    R = sp.Matrix([[num(mats["R"][a, a])]])
    w1, w2, wz1, wz2 = (num(w) for w in widths)
    e = sp.Matrix([E1, E2])
    zf = sp.Matrix([wz1 * sp.cos(TH), wz2 * sp.sin(TH)])  # psi_f(z_f) = 1
    iA2s = A2s.inv()
    Qp = iA2s.T * Q_z * iA2s
    a_1 = sp.Matrix(a1(ax, E1, E2, FTS))  # (2.11)
    a_2 = sp.Matrix(a2(ax, E1, E2, FTS))
    a_0 = a_1 - A1 * iA2s * a_2  # (4.4)
    B_0 = -A1 * iA2s * B2  # (4.4)
    R_0 = R + B2.T * Qp * B2  # (4.5)
    iR0 = R_0.inv()
    s_0 = B2.T * Qp * a_2  # (4.5) with s = 0
    g = e.T * P_s  # dV_s/de_s as in (4.10), (A.13)
    p = (g * B_0 * iR0 * B_0.T * g.T)[0] / 4  # (A.1)
    p_0 = p + (a_2.T * Qp * a_2)[0]  # (4.5) with s = 0
    u_s = -iR0 * (s_0 + B_0.T * g.T / 2)  # (4.7), (4.10)
    z_s = -iA2s * (a_2 + B2 * u_s)  # (4.3)
    abar = a_0 + B_0 * u_s  # (4.11)
    K = -R.inv() * B2.T * P_f  # (4.15)
    Mz = Q_z + P_f * B2 * R.inv() * B2.T * P_f  # (A.20)
    We, Wz = sp.diag(1 / w1, 1 / w2), sp.diag(1 / wz1, 1 / wz2)
    nrm = lambda v: sp.sqrt((v.T * v)[0])  # noqa: E731
    psi = nrm(We * e)
    force = f_ts(E1, tip) if a == 2 and not exact else sp.Integer(0)
    t = {
        "psi": psi,
        "a_1": nrm(We * a_1),
        "a_2": nrm(Wz * a_2),
        "p": p,
        "zQz": (zf.T * Q_z * zf)[0],
        "A5": p_0 + 2 * (s_0.T * u_s)[0] + (u_s.T * R_0 * u_s)[0],  # (A.5)
        "A6": p_0 - (s_0.T * iR0 * s_0)[0],  # (A.6)
        "A8": nrm(We * (a_0 - B_0 * iR0 * s_0)),  # (A.8)
        "A10": nrm(Wz.inv() * (-2 * Q_z * iA2s * a_2)),  # (A.10), s = 0; a row vector: dual norm
        "A13": nrm(We.inv() * g.T),  # (A.13), dual norm
        "A16": (g * abar)[0],  # (A.16)
        "A18": (zf.T * Mz * zf)[0],  # (A.18)/(A.19)
        "A21": nrm(We * A1 * zf),  # (A.21), B_1 = 0
        "A24": (g * A1 * zf)[0],  # (A.24)
        "A54_w": nrm(Wz.inv() * 2 * (Q_z * z_s + K.T * R * u_s)),  # A.5.4: linear part in z_f
        "A27": 2 * (g * abar)[0],  # (A.27)
        "abar": nrm(We * abar),
    }
    if not exact:  # the constants of epsilon* (ez-space: the exact terms are never used for them)
        # fast-subsystem remainder of (2.11): (A_2 - A_2s) z_s / eps, O(1) as eps -> 0
        D_eps = sp.Matrix([[0, 0], [-ax.eps * ax.k_p / ax.m_p, -ax.c_p / ax.m_p]])  # = (A_2 - A_2s)/eps, (2.11), (4.2)
        # dz_s/de through F_ts(e_1): the chain rule on the substituted force
        z_s_f = z_s.subs(FTS, force)
        J_zs = z_s_f.jacobian(e)
        t["beta2"] = 2 * (zf.T * P_f * (D_eps * z_s_f - J_zs * abar.subs(FTS, force)))[0]
        t["gamma"] = 2 * (zf.T * P_f * J_zs * A1 * zf)[0]
    return AxisTerms(a, t, force, tuple(float(w) for w in widths), has_force=a == 2)


# ---------------------------------------------------------------------------------------
# extremes of a ratio over the box


@dataclass
class Extremum:
    value: float  # the constant
    point: dict[str, float]  # worst point, SI
    axis: str
    scale: float  # median |ratio| over the samples (for the positivity tolerance)
    samples: int
    dropped: int  # samples where the ratio was not finite


def numeric(expr: sp.Expr, at: AxisTerms) -> Callable:
    """numpy function (e_1, e_2, theta) of a term on axis ``at``, F_ts substituted; NaN/inf
    where it is not defined."""
    f = sp.lambdify((E1, E2, TH), expr.subs(FTS, at.force), modules="numpy", cse=True)

    def fn(e1, e2, th):
        with np.errstate(all="ignore"):
            return np.broadcast_to(np.asarray(f(e1, e2, th), dtype=float), np.broadcast(e1, e2, th).shape)

    return fn


def _grid(space: str, w1: float, w2: float, n: int | None):
    """Normalised sample points (v1, v2, th): the box; two shrunken copies that resolve
    the limit at the origin; and, in e-space, copies squeezed along one axis only (F_ts
    acts on scales of e_1 ~ 1e-13 m, far below the box's)."""
    if space == "e":
        k = n or GRID_E
        g = np.linspace(-1, 1, k)
        V1, V2 = np.meshgrid(g, g, indexing="ij")
        base = [V1.ravel(), V2.ravel(), np.zeros(V1.size)]
        scales = [(1, 1), (1e-3, 1e-3), (1e-6, 1e-6), (1e-2, 1), (1e-4, 1), (1e-6, 1), (1, 1e-2), (1, 1e-4), (1, 1e-6)]
    else:
        k1, k2, k3 = GRID_EZ if n is None else (n, n, max(8, n // 2))
        g1, g3 = np.linspace(-1, 1, k1), np.linspace(0, np.pi, k3, endpoint=False)
        V1, V2, TH_ = np.meshgrid(g1, np.linspace(-1, 1, k2), g3, indexing="ij")
        base = [V1.ravel(), V2.ravel(), TH_.ravel()]
        scales = [(1, 1), (1e-3, 1e-3), (1e-6, 1e-6)]
    pts = [np.concatenate([s1 * base[0] for s1, _ in scales]),
           np.concatenate([s2 * base[1] for _, s2 in scales]),
           np.concatenate([base[2]] * len(scales))]
    keep = (pts[0] != 0) | (pts[1] != 0)
    return [p[keep] for p in pts]


def extremum(num: Callable, den: Callable, at: AxisTerms, kind: str, space: str, grid: int | None = None) -> Extremum:
    """inf or sup (``kind``) of num/den over one axis' box: dense sampling, then L-BFGS-B
    from the six worst samples (in normalised coordinates)."""
    w1, w2 = at.widths[0], at.widths[1]
    v1, v2, th = _grid(space, w1, w2, grid)
    with np.errstate(all="ignore"):
        r = num(w1 * v1, w2 * v2, th) / den(w1 * v1, w2 * v2, th)
    ok = np.isfinite(r)
    dropped = int((~ok).sum())
    if not ok.any():
        raise InputError(f"verify: no finite value of a ratio on axis {AXES[at.axis]} of D (check [verify] widths)")
    sign = 1.0 if kind == "inf" else -1.0
    rs = np.where(ok, sign * r, np.inf)
    scale = float(np.median(np.abs(r[ok])))  # robust against the blow-up near contact
    order = np.argsort(rs)[:6]
    best_v, best_x = rs[order[0]], (v1[order[0]], v2[order[0]], th[order[0]])

    def obj(x):
        with np.errstate(all="ignore"):
            val = sign * num(w1 * x[0], w2 * x[1], x[2]) / den(w1 * x[0], w2 * x[1], x[2])
        val = float(val)
        return val / scale if np.isfinite(val) else 1e300

    bounds = [(-1, 1), (-1, 1), (-2 * np.pi, 3 * np.pi) if space != "e" else (0, 0)]  # theta: periodic
    for i in order:
        x0 = np.array([v1[i], v2[i], th[i]])
        if abs(x0[0]) < 1e-2 and abs(x0[1]) < 1e-2:  # near the origin: stay on its scale
            s = max(abs(x0[0]), abs(x0[1]))
            bnd = [(-s, s), (-s, s), bounds[2]]
        else:
            bnd = bounds
        res = so.minimize(obj, x0, method="L-BFGS-B", bounds=bnd, options={"maxiter": 200})
        v = res.fun * scale
        if np.isfinite(v) and v < best_v and not (res.x[0] == 0 and res.x[1] == 0):
            best_v, best_x = v, tuple(res.x)
    pt = {"e_1 [m]": float(w1 * best_x[0]), "e_2 [m/s]": float(w2 * best_x[1])}
    if space != "e":
        pt["z_f1 [N]"] = float(at.widths[2] * np.cos(best_x[2]))
        pt["z_f2 [N/s]"] = float(at.widths[3] * np.sin(best_x[2]))
    return Extremum(float(sign * best_v), pt, AXES[at.axis], scale, int(ok.sum()), dropped)


# ---------------------------------------------------------------------------------------
# the conditions


@dataclass
class Bound:
    """One constant of a condition: the inf or sup of a ratio, and what it must satisfy:
    "positive" (> TOL x scale), "negative" (sup < 0; the constant is reported as -sup),
    or "finite"."""

    name: str
    kind: str
    num: str
    den: str
    space: str
    need: str
    flip: bool = False  # report -value (alpha_1 = -sup, alpha_0 = -inf)


@dataclass
class Result:
    """Verdict of one condition."""

    id: str
    title: str
    statement: str  # LaTeX
    expression: str  # LaTeX of the z-axis middle term, numbers to 4 digits
    passed: bool
    constants: dict[str, float]
    worst: dict[str, dict]
    method: str
    detail: str = ""
    figure: str | None = None
    bounds: list[Bound] = field(default_factory=list)
    found: dict[str, "BoundResult"] = field(default_factory=dict)
    matrix: np.ndarray | None = None  # a matrix the condition is about (the (4.17) blocks)

    @property
    def kind(self) -> str:
        """NECESSARY or SUFFICIENT (the table KIND at the end of this module)."""
        return KIND[self.id][0]


# (id, title, statement, figure, middle term, bounds); denominators: "psi", "psi2",
# "one" (psi_f = 1 by construction), or a term name.
DOMAIN_CONDITIONS = [
    ("2.3.1(c)", "a_1, a_2 and p vanish only at e = 0",
     r"a_1(e) = 0 \Rightarrow e = 0,\quad a_2(e) = 0 \Rightarrow e = 0,\quad p(e) = 0 \Rightarrow e = 0",
     None, "p",
     [Bound("min |a_1|/psi", "inf", "a_1", "psi", "e", "positive"),
      Bound("min |a_2|/psi", "inf", "a_2", "psi", "e", "positive"),
      Bound("min p/psi^2", "inf", "p", "psi2", "e", "positive")]),
    ("A.2.1", "p(e) + s'z + z'Q_z z positive definite (s = 0)",
     r"p(e) + s^T(e) z + z^T Q_z z > 0 \quad \forall (e, z) \neq 0",
     None, "p",
     [Bound("min p/psi^2", "inf", "p", "psi2", "e", "positive"),
      Bound("min z'Q_z z/psi_f^2", "inf", "zQz", "one", "ez", "positive")]),
    ("A.2.3", "p_0 + 2 s_0'u_s + u_s'R_0 u_s > 0 for e != 0  (A.5)",
     r"p_0(e) + 2 s_0^T(e) u_s + u_s^T R_0 u_s > 0 \quad \forall e \neq 0", "A.1", "A5",
     [Bound("min (A.5)/psi^2", "inf", "A5", "psi2", "e", "positive")]),
    ("A.3.1(i)", "c_1 psi^2 <= p_0 - s_0'R_0^-1 s_0 <= c_2 psi^2  (A.6)",
     r"c_1 \psi(e)^2 \le p_0(e) - s_0^T(e) R_0^{-1} s_0(e) \le c_2 \psi(e)^2", "A.2", "A6",
     [Bound("c_1", "inf", "A6", "psi2", "e", "positive"), Bound("c_2", "sup", "A6", "psi2", "e", "finite")]),
    ("A.3.1(ii)", "||a_0 - B_0 R_0^-1 s_0|| <= c_3 psi  (A.8)",
     r"\| a_0(e) - B_0 R_0^{-1} s_0(e) \| \le c_3 \psi(e)", "A.3", "A8",
     [Bound("c_3", "sup", "A8", "psi", "e", "finite")]),
    ("A.3.1(iii)", "||s - 2 Q_z A_2s^-1 a_2|| <= c_4 psi  (A.10)",
     r"\| s(e) - 2 Q_z A_{2s}^{-1} a_2(e) \| \le c_4 \psi(e)", "A.4", "A10",
     [Bound("c_4", "sup", "A10", "psi", "e", "finite")]),
    ("A.4.1", "||dV_s/de_s|| <= c psi  (A.13)",
     r"\left\| \frac{\partial V_s}{\partial e_s} \right\| \le c\, \psi(e)", "A.5", "A13",
     [Bound("c", "sup", "A13", "psi", "e", "finite")]),
    ("A.4.2", "-alpha_0 psi^2 <= dV_s/de_s abar_0 <= -alpha_1 psi^2  (A.16)",
     r"-\alpha_0 \psi^2(e) \le \frac{\partial V_s}{\partial e_s} \bar a_0(e) \le -\alpha_1 \psi^2(e)", "A.6", "A16",
     [Bound("alpha_1", "sup", "A16", "psi2", "e", "negative", flip=True),
      Bound("alpha_0", "inf", "A16", "psi2", "e", "finite", flip=True)]),
    ("A.5.1", "-z_f'(Q_z + P_f B_2 R^-1 B_2'P_f) z_f <= -alpha_2 psi_f^2  (A.18)",
     r"-z_f^T (Q_z + P_f B_2 R^{-1} B_2^T P_f) z_f \le -\alpha_2 \|z_f\|^2", "A.7", "A18",
     [Bound("alpha_2", "inf", "A18", "one", "ez", "positive")]),
    ("A.5.2", "||(A_1 - B_1 R^-1 B_2'P_f) z_f|| <= b_1 psi_f  (A.21)",
     r"\| (A_1 - B_1 R^{-1} B_2^T P_f) z_f \| \le b_1 \|z_f\|", "A.8", "A21",
     [Bound("b_1", "sup", "A21", "one", "ez", "finite")]),
    ("A.5.3", "|dV_s/de (A_1 - B_1 R^-1 B_2'P_f) z_f| <= beta_1 psi psi_f  (A.24)",
     r"\left\| \frac{\partial V_s}{\partial e} (A_1 - B_1 R^{-1} B_2^T P_f) z_f \right\| \le \beta_1 \psi \|z_f\|", "A.9", "A24",
     [Bound("beta_1", "sup", "|A24|", "psi", "ez", "finite")]),
    ("A.5.4", "|p + s'z + z'Q_z z + u_c'R u_c - p_0 - 2 s_0'u_s - u_s'R_0 u_s| <= delta_1 psi_f^2 + delta_2 psi psi_f",
     r"\| p + s^T z + z^T Q_z z + u_c^T R u_c - p_0 - 2 s_0^T u_s - u_s^T R_0 u_s \| \le \delta_1 \|z_f\|^2 + \delta_2 \psi \|z_f\|",
     "A.10", "A54_w",
     [Bound("delta_1", "sup", "|A18|", "one", "ez", "finite"), Bound("delta_2", "sup", "A54_w", "psi", "e", "finite")]),
    ("A.6", "dV_s/dt < 0 for e != 0  (A.27)", r"\dot V_s(e) < 0 \quad \forall e \neq 0", "A.11", "A27",
     [Bound("max dV_s/dt / psi^2", "sup", "A27", "psi2", "e", "negative")]),
    ("4.2.1 (B.1)", "k_1 |dV_s|^2 <= -dV_s abar_0 <= k_2 |dV_s|^2,  k_3 |abar_0|^2 <= -dV_s abar_0 <= k_4 |abar_0|^2",
     r"k_1 \frac{\partial V_s}{\partial e_s}\frac{\partial V_s}{\partial e_s}^T \le -\frac{\partial V_s}{\partial e_s}\bar a_0 "
     r"\le k_2 \frac{\partial V_s}{\partial e_s}\frac{\partial V_s}{\partial e_s}^T,\quad "
     r"k_3 \bar a_0^T \bar a_0 \le -\frac{\partial V_s}{\partial e_s}\bar a_0 \le k_4 \bar a_0^T \bar a_0", "B.1", "A16",
     [Bound("k_1", "inf", "-A16", "A13^2", "e", "positive"), Bound("k_2", "sup", "-A16", "A13^2", "e", "finite"),
      Bound("k_3", "inf", "-A16", "abar^2", "e", "positive"), Bound("k_4", "sup", "-A16", "abar^2", "e", "finite")]),
]

# constants of the composite-Lyapunov bound (Theorem 4.2.2), with the true gradient of V_s = e'P_s e
EPS_BOUNDS = [
    Bound("beta_2", "sup", "|beta2|", "psi", "ez", "finite"),
    Bound("gamma", "sup", "|gamma|", "one", "ez", "finite"),
]


def bound_term(name: str, at: AxisTerms) -> sp.Expr:
    """The expression a Bound names: a term, "one", "psi2", "|t|", "-t" or "t^2"."""
    t = at.terms
    if name == "one":
        return sp.Integer(1)
    if name == "psi2":
        return t["psi"] ** 2
    if name.startswith("|"):
        return sp.Abs(t[name.strip("|")])
    if name.startswith("-"):
        return -t[name[1:]]
    if name.endswith("^2"):
        return t[name[:-2]] ** 2
    return t[name]


def _quadratic(expr: sp.Expr) -> sp.Matrix | None:
    """The symmetric H with expr = e'He, if expr is a quadratic form in e (else None)."""
    ex = sp.expand(expr)
    if ex.has(TH) or not ex.is_polynomial(E1, E2):
        return None
    poly = sp.Poly(ex, E1, E2)
    if any(sum(m) != 2 for m in poly.monoms()):
        return None
    c = lambda i, j: poly.coeff_monomial(E1**i * E2**j)  # noqa: E731
    return sp.Matrix([[c(2, 0), c(1, 1) / 2], [c(1, 1) / 2, c(0, 2)]])


def exact_extremum(b: Bound, at: AxisTerms) -> tuple[float, bool] | None:
    """inf/sup of an e-space ratio whose terms are quadratic forms (or norms of linear
    maps) in e, on exact-rational terms: the extreme eigenvalue of the pencil (H_num,
    H_den) (its square root for norms). Returns (value, meets) with ``meets`` decided in
    exact arithmetic (signs of the pencil's determinant and trace), or None when the
    terms are not of that kind."""
    if b.space != "e":
        return None
    num, den = (bound_term(k, at) for k in (b.num, b.den))
    if at.has_force and (num.has(FTS) or den.has(FTS)):
        return None  # not a quadratic form in e on the z axis
    num, den = num.subs(FTS, 0), den.subs(FTS, 0)
    root = b.den in ("psi",)
    Hn = _quadratic(num**2 if root else num)
    Hd = _quadratic(den**2 if root else den)
    if Hn is None or Hd is None:
        return None
    # lambda solves det(Hn - lambda Hd) = 0: a quadratic with rational coefficients
    lam = sp.Symbol("lambda")
    ch = sp.Poly((Hn - lam * Hd).det(), lam)
    c2, c1, c0 = (ch.coeff_monomial(lam**k) for k in (2, 1, 0))
    disc = c1**2 - 4 * c2 * c0  # exact; >= 0 for a symmetric pencil with H_den > 0
    with mp.workdps(40):
        r = [(-mp.mpf(sp.Float(c1, 45)) + sg * mp.sqrt(mp.mpf(sp.Float(max(disc, 0), 45)))) / (2 * mp.mpf(sp.Float(c2, 45)))
             for sg in (-1, 1)]
        roots = sorted(float(x) for x in r)
    val = roots[0] if b.kind == "inf" else roots[-1]
    # exact sign of the extreme root: roots of c2 l^2 + c1 l + c0 with c2 = det H_den > 0
    if b.need == "positive":  # both roots > 0 iff c0/c2 > 0 and -c1/c2 > 0 (inf only)
        meets = bool(c0 / c2 > 0 and -c1 / c2 > 0)
    elif b.need == "negative":  # both roots < 0
        meets = bool(c0 / c2 > 0 and -c1 / c2 < 0)
    else:
        meets = True
    if root:
        val = float(np.sqrt(max(val, 0.0)))
    return val, meets


@dataclass
class BoundResult:
    value: float
    meets: bool
    worst: Extremum
    exact: dict[str, float]  # axis -> exact constant (x, y when applicable)
    sampled: dict[str, float]  # axis -> sampled constant
    certificate: object | None = None  # afmgen.verify.certify.Certificate of the z axis (--certify)


def _certify_z(b: Bound, at: AxisTerms, constant: float, tip: Tip):
    """Interval proof of the z-axis bound (``afmgen.verify.certify``).

    When the sampled verdict holds, the proof is of the verdict with a margin: the
    sampled constant halved (a lower bound; doubled for an upper one). A counterexample
    to that means the search missed a worse point: its ratio replaces the constant and
    the proof is retried. When the sampled verdict fails, the bare requirement (constant
    0) is refuted by a certified counterexample, or proved after all.
    Returns (certificate, best constant seen) or None where the terms are not of the
    form the prover handles (or D reaches the sample)."""
    from afmgen.verify.certify import certify, exact_z_b, quadratic3, ratio_at  # noqa: PLC0415

    if at.widths[0] >= tip.z_b:
        return None
    num, den = bound_term(b.num, at), bound_term(b.den, at)
    root = b.den == "psi"
    Hn = quadratic3(num**2 if root else num, E1, E2, FTS)
    Hd = quadratic3(den**2 if root else den, E1, E2, FTS)
    if Hn is None or Hd is None:
        return None
    holds = {"positive": constant > 0, "negative": constant < 0, "finite": True}[b.need]
    best = constant
    for _ in range(6):
        if holds:
            c = best - 0.5 * abs(best) if b.kind == "inf" else best + abs(best)
        else:
            c = 0.0
        cert = certify(Hn, Hd, b.kind, np.sign(c) * c * c if root else c, at.widths[:2], tip)
        cert.constant = c  # the constant of the ratio itself (the prover works on its square for norms)
        if cert.status != "counterexample" or not holds:
            return cert, best
        r = ratio_at(Hn, Hd, cert.point, tip, exact_z_b(tip))
        r = float(np.sqrt(r)) if root else r
        best = min(best, r) if b.kind == "inf" else max(best, r)
        if (b.need == "positive" and best <= 0) or (b.need == "negative" and best >= 0):
            holds = False
    return cert, best


def _bound(b: Bound, ats: list[AxisTerms], grid, exact_ats: list[AxisTerms | None], tip: Tip | None = None) -> BoundResult:
    per = [extremum(numeric(bound_term(b.num, at), at), numeric(bound_term(b.den, at), at), at, b.kind, b.space, grid) for at in ats]
    values, meets, exact, sampled = [], [], {}, {}
    for a, ex in enumerate(per):
        sampled[AXES[a]] = ex.value
        ex_exact = exact_extremum(b, exact_ats[a]) if exact_ats[a] is not None else None
        if ex_exact is not None:
            exact[AXES[a]] = ex_exact[0]
            values.append(ex_exact[0])
            meets.append(ex_exact[1])
        else:
            values.append(ex.value)
            meets.append(_meets(b, ex))
    cert = None
    if tip is not None and b.space == "e" and "z" not in exact:
        got = _certify_z(b, ats[2], sampled["z"], tip)
        if got is not None:
            cert, best = got
            if best != sampled["z"]:  # the prover found a worse point than the search
                sampled["z"] = values[2] = best
            if cert.status == "counterexample":
                meets[2] = False
            elif cert.status == "proved":
                meets[2] = True
    pick = int(np.argmin(values) if b.kind == "inf" else np.argmax(values))
    worst = per[pick]
    worst.samples, worst.dropped = sum(x.samples for x in per), sum(x.dropped for x in per)
    return BoundResult(values[pick], all(meets), worst, exact, sampled, cert)


def _meets(b: Bound, ex: Extremum) -> bool:
    """Sampled verdict: a lower bound counts as positive (an upper one as negative) when it
    clears TOL x the median |ratio| on its axis (rounding of the ratio is far below)."""
    if b.need == "positive":
        return ex.value > TOL * ex.scale
    if b.need == "negative":
        return ex.value < -TOL * ex.scale
    return bool(np.isfinite(ex.value))


def _display(expr: sp.Expr, at: AxisTerms) -> str:
    """LaTeX of a term on one axis, z_f written out, numbers to 4 digits."""
    zf1, zf2 = sp.symbols("z_{f1} z_{f2}", real=True)
    w = at.widths
    ex = expr.subs({sp.cos(TH): zf1 / w[2], sp.sin(TH): zf2 / w[3]})
    return sp.latex(sp.N(ex, 4))


# ---------------------------------------------------------------------------------------
# conditions decided symbolically or by linear algebra


def _symbolic_checks(model: ModelFile, dom: Domain, mats: dict | None, design_error: str | None) -> list[Result]:
    axes, tip = axes_from_model(model.plant)
    out = []
    # 2.3.1(a): differentiability on D. f_ts (2.4) is rational in the gap z_b + e_1z with
    # its only pole at gap 0; A_2, A_2s are constant and invertible (det = sigma_z1 > 0).
    gap_min = tip.z_b - dom.e1[2]
    ts = tip_symbols()
    z_b = z_b_exact(ts)
    e = sp.Symbol("e_1z", real=True)
    den = sp.denom(sp.together(f_ts(e, ts, z_b)))
    poles = sorted({r for f, _ in sp.factor_list(den)[1] if f.has(e) for r in sp.solve(f, e)}, key=str)
    ax_s = axis_symbols()
    det_A2 = sp.simplify(sp.Matrix(blocks(ax_s)["A22"]).det())
    det_A2s = sp.simplify(sp.Matrix(blocks(ax_s)["A22s"]).det())
    dets = [float(sp.Matrix(blocks(ax)["A22"]).det()) for ax in axes]
    ok = gap_min > 0 and all(d != 0 for d in dets)
    out.append(Result(
        "2.3.1(a)", "a_1, a_2, A_2, A_2^-1, B_2, p, s, R, Q_z differentiable on D",
        r"F_{ts} \in C^\infty(D) \iff z_b + e_{1z} > 0 \text{ on } D;\quad \det A_2 \neq 0",
        sp.latex(det_A2), ok, {"min gap z_b + e_1z on D [m]": gap_min, "det A_2 (per axis)": min(dets)},
        {}, "symbolic: poles of f_ts at e_1z = " + ", ".join(sp.latex(p) for p in poles)
        + f"; det A_2 = {sp.latex(det_A2)}, det A_2s = {sp.latex(det_A2s)} (symbols positive)",
        "" if ok else f"D reaches the sample: e_1z = -{dom.e1[2]:.3g} m >= z_b = {tip.z_b:.4g} m, f_ts has a pole in D"))
    # 2.3.1(b) and A.2.2: the origin is an equilibrium; symbolic with the parameters as symbols
    F0 = sp.simplify(f_ts(0, ts, z_b))
    a10 = [sp.simplify(sp.sympify(x).subs(FTS, F0)) for x in a1(ax_s, 0, 0, FTS)]
    a20 = [sp.simplify(sp.sympify(x).subs(FTS, F0)) for x in a2(ax_s, 0, 0, FTS)]
    ok = F0 == 0 and all(x == 0 for x in a10 + a20)
    out.append(Result("2.3.1(b)", "a_1(0) = 0, a_2(0) = 0, p(0) = 0", r"a_1(0) = 0,\ a_2(0) = 0,\ p(0) = 0",
                      sp.latex(F0), ok, {"f_ts(0) [N]": float(f_ts(0.0, tip))}, {},
                      "symbolic: f_ts(0) simplifies to 0 with z_b = (R_H/(30 A_H))^(1/6); p is a quadratic form"))
    _, a0_, _, (e1s, e2s, Fs, _) = slow_reduction()
    a00 = [sp.simplify(x.subs({e1s: 0, e2s: 0, Fs: F0})) for x in a0_]
    out.append(Result("A.2.2", "a_0(0) = 0  (A.4)", r"a_0(0) = 0", sp.latex(sp.Matrix(a00)), all(x == 0 for x in a00),
                      {"|a_0(0)|": 0.0 if all(x == 0 for x in a00) else float("nan")}, {},
                      "symbolic: a_0 from solving (4.2) for z_s and substituting into (4.1), at e = 0"))
    out.append(Result("A.3.2", "V_s(0) = 0", r"V_s(0) = 0^T P_s\, 0 = 0", "0", True, {"V_s(0)": 0.0}, {},
                      "symbolic: V_s = e^T P_s e is a quadratic form"))
    # 2.3.1(d): Q_z, R positive definite; and the slow Lyapunov design (4.9) exists with P_s > 0
    nl = model.weights["nonlinear"]
    lam = [nl.q_z1, nl.q_z2, *nl.r]
    out.append(Result("2.3.1(d)", "Q_z and R positive definite", r"Q_z \succ 0,\ R \succ 0", "", min(lam) > 0,
                      {"min eig(Q_z), eig(R)": float(min(lam))}, {}, "eigenvalues of the diagonal weights (Table 4.1)"))
    A0 = slow_matrices(stacked_blocks(axes))[0]
    ev = np.linalg.eigvals(A0)
    hurwitz = bool(np.max(ev.real) < 0)
    consts = {"max Re eig(A_0) [1/s]": float(np.max(ev.real))}
    if mats is not None:
        ps = np.linalg.eigvalsh((mats["P_s"] + mats["P_s"].T) / 2)
        consts["min eig(P_s)"] = float(ps.min())
        pd_ok = bool(ps.min() > 0)
    else:
        pd_ok = False
    out.append(Result("4.2.1(a)", "V_s = e'P_s e positive definite: A_0 Hurwitz, P_s > 0 from (4.9)",
                      r"A_0 \text{ Hurwitz},\ P_s A_0 + A_0^T P_s = -Q_e,\ P_s \succ 0", "", hurwitz and pd_ok, consts, {},
                      "eigenvalues of A_0 (linear part of a_0, (4.4)) and of the solved P_s",
                      design_error or ("" if hurwitz else "A_0 is not Hurwitz")))
    return out


def rank_condition(model: ModelFile) -> Result:
    """Assumption 4.2.2 (4.17): rank [B_2, A_2 B_2, ..., A_2^5 B_2] = 6.

    Two methods: the SVD of the column-scaled 6x18 matrix, and the exact rank of the
    per-axis 2x2 controllability matrix [b, A_22 b] with symbolic parameters (its
    determinant is -b_2^2, nonzero for positive K_t*, T, M_p)."""
    axes, _ = axes_from_model(model.plant)
    b = stacked_blocks(axes)
    A2, B2 = b["A22"], b["B2"]
    blocks_ = [np.linalg.matrix_power(A2, k) @ B2 for k in range(6)]
    C = np.hstack(blocks_)
    Cs = C / np.linalg.norm(C, axis=0)
    sv = np.linalg.svd(Cs, compute_uv=False)
    rank = int(np.sum(sv > sv[0] * 1e-12))
    ax = axis_symbols()
    bl = blocks(ax)
    A, Bv = sp.Matrix(bl["A22"]), sp.Matrix(bl["B2"])
    det = sp.factor(sp.Matrix.hstack(Bv, A * Bv).det())
    z2rows = {f"A_2^{k} B_2 (z_2 row, x)": float(blk[3, 0]) for k, blk in enumerate(blocks_)}
    res = Result("4.2.2 (4.17)", "rank [B_2, A_2 B_2, ..., A_2^5 B_2] = 6",
                 r"\operatorname{rank}[B_2, A_2 B_2, \dots, A_2^5 B_2] = 6", sp.latex(det), rank == 6,
                 {"rank": rank, "smallest singular value (column-scaled)": float(sv[-1]), **z2rows}, {},
                 f"SVD of the column-scaled matrix; exact per-axis det [b, A_22 b] = {sp.latex(det)}")
    res.matrix = C  # the 6x18 matrix, printed block by block in the report
    return res


# ---------------------------------------------------------------------------------------
# everything


@dataclass
class Conditions:
    domain: Domain
    results: list[Result]
    eps: float
    eps_star: float | None
    eps_constants: dict[str, float]
    terms: list[AxisTerms] | None


def _not_evaluated(eps: float, err: str | None) -> list[Result]:
    """The domain conditions and the epsilon* bound as failed results when there is no design."""
    out = [Result(cid, title, stmt, "", False, {}, {}, "not evaluated", f"no design: {err}", fig)
           for cid, title, stmt, fig, *_ in DOMAIN_CONDITIONS]
    out.append(Result("4.2.2 (eps*)", "epsilon below the bound epsilon* of Theorem 4.2.2", "", "", False,
                      {"epsilon": eps, "epsilon*": float("nan")}, {}, "not evaluated", f"no design: {err}"))
    return out


def _search_method(bounds, brs: list[BoundResult]) -> str:
    """How a domain condition's bounds were searched: sampling, exact axes, certificates, dropped samples."""
    dropped = sum(br.worst.dropped for br in brs)
    n_exact = sorted({a for br in brs for a in br.exact})
    certs = [f"{b.name} on z {br.certificate.status} ({br.certificate.cells} cells)" for b, br in zip(bounds, brs)
             if br.certificate is not None]
    return (f"per-axis dense sampling ({brs[0].worst.samples} points) + L-BFGS-B from the 6 worst"
            + (f"; exact pencil eigenvalues on {', '.join(n_exact)} (quadratic forms)" if n_exact else "")
            + (f"; interval branch and bound: {', '.join(certs)}" if certs else "")
            + (f"; {dropped} samples not finite (dropped)" if dropped else ""))


def _domain_result(cond, ats, exact_ats, grid, tip, found: dict[str, BoundResult]) -> Result:
    """One condition of DOMAIN_CONDITIONS searched on the domain; its bounds are recorded in ``found``."""
    cid, title, stmt, fig, middle, bounds = cond
    consts, worst, ok = {}, {}, True
    for b in bounds:
        br = _bound(b, ats, grid, exact_ats, tip)
        found[f"{cid}:{b.name}"] = br
        consts[b.name] = -br.value if b.flip else br.value
        worst[b.name] = {"axis": br.worst.axis, **br.worst.point}
        ok &= br.meets
    brs = [found[f"{cid}:{b.name}"] for b in bounds]
    method = _search_method(bounds, brs)
    detail = "" if ok else "; ".join(
        f"{b.name} = {consts[b.name]:.4g} (worst point {worst[b.name]})" for b, br in zip(bounds, brs) if not br.meets)
    return Result(cid, title, stmt, _display(bound_term(middle, ats[2]), ats[2]), ok, consts, worst, method,
                  detail, fig, bounds, {b.name: found[f"{cid}:{b.name}"] for b in bounds})


def _epsilon_star(found: dict[str, BoundResult], ats, exact_ats, grid,
                  eps: float) -> tuple[Result, dict[str, float], float | None]:
    """Theorem 4.2.2's condition epsilon < epsilon*, with the per-axis constants and epsilon*."""
    # Theorem 4.2.2: composite Lyapunov function nu = (1-d) V_s + d W, W = z_f'P_f z_f
    # (Kokotovic, Khalil & O'Reilly ch. 7; Khalil, Nonlinear Systems, Thm 11.3):
    # eps* = alpha_1 alpha_2 / (alpha_1 gamma + beta_1 beta_2), with V_s = e'P_s e, i.e.
    # twice the thesis' gradient in alpha_1 and beta_1. The axes are decoupled, so the
    # argument is made per axis (each has its own nu) and eps* is the smallest of the three.
    per = {"alpha_1": (found["A.4.2:alpha_1"], -2.0), "alpha_2": (found["A.5.1:alpha_2"], 1.0),
           "beta_1": (found["A.5.3:beta_1"], 2.0)}
    for b in EPS_BOUNDS:
        per[b.name] = (_bound(b, ats, grid, exact_ats), 1.0)
    c: dict[str, float] = {}
    stars = {}
    for name in AXES:
        k = {key: f * br.exact.get(name, br.sampled[name]) for key, (br, f) in per.items()}
        c.update({f"{key} ({name})": val for key, val in k.items()})
        ok_a = k["alpha_1"] > 0 and k["alpha_2"] > 0
        stars[name] = k["alpha_1"] * k["alpha_2"] / (k["alpha_1"] * k["gamma"] + k["beta_1"] * k["beta_2"]) if ok_a else None
        c[f"epsilon* ({name})"] = stars[name] if ok_a else float("nan")
    missing = [a for a, x in stars.items() if x is None]
    eps_star = None if missing else min(stars.values())
    ok = eps_star is not None and eps < eps_star
    why = (f"epsilon = {eps:g} is not below epsilon* = {eps_star:.4g}" if eps_star is not None else
           f"epsilon* does not exist on the {', '.join(missing)} axis: alpha_1 <= 0 there (A.4.2 fails, dV_s/dt is not "
           "negative definite) or alpha_2 <= 0 (A.5.1)")
    res = Result(
        "4.2.2 (eps*)", "epsilon below the bound epsilon* of Theorem 4.2.2",
        r"\epsilon < \epsilon^* = \min_{axes} \frac{\alpha_1 \alpha_2}{\alpha_1 \gamma + \beta_1 \beta_2}", "", ok,
        {"epsilon": eps, "epsilon*": eps_star if eps_star is not None else float("nan"),
         **{f"epsilon* ({a})": c[f"epsilon* ({a})"] for a in AXES}}, {},
        "composite Lyapunov bound per axis (KKO ch. 7 / Khalil Thm 11.3) from the constants above; "
        "beta_2, gamma searched like them",
        "" if ok else why)
    return res, c, eps_star


def check(model: ModelFile, grid: int | None = None, progress: Callable[[str], None] | None = None,
          certify: bool = False) -> Conditions:
    """Every condition of Appendices A and B on the model's domain, and epsilon*.
    ``certify``: prove the z-axis e-space bounds by interval branch and bound."""
    if "nonlinear" not in model.weights:
        raise InputError(f"{model.name}: verify: needs [controller.nonlinear] (Appendices A and B are conditions "
                         "of the nonlinear design), which is missing")
    say = progress or (lambda s: None)
    dom = domain(model)
    axes, tip = axes_from_model(model.plant)
    try:
        d = design(model, "nonlinear")
        mats, err = d.matrices, None
    except InputError as exc:
        mats, err = None, str(exc)
    results = _symbolic_checks(model, dom, mats, err)
    results.append(rank_condition(model))
    eps = model.plant.epsilon
    if mats is None:
        results.extend(_not_evaluated(eps, err))
        return Conditions(dom, _ordered(results), eps, None, {}, None)
    widths = [(dom.e1[a], dom.e2[a], dom.z1[a], dom.z2[a]) for a in range(3)]
    ats = [axis_terms(axes[a], tip, mats, a, widths[a]) for a in range(3)]
    exact_ats = [axis_terms(axes[a], tip, mats, a, widths[a], exact=True) for a in range(3)]
    found: dict[str, BoundResult] = {}
    for cond in DOMAIN_CONDITIONS:
        say(f"verify: {cond[0]} ...")
        results.append(_domain_result(cond, ats, exact_ats, grid, tip if certify else None, found))
    say("verify: epsilon* ...")
    eps_result, c, eps_star = _epsilon_star(found, ats, exact_ats, grid, eps)
    results.append(eps_result)
    return Conditions(dom, _ordered(results), eps, eps_star, c, ats)


ORDER = ["2.3.1(a)", "2.3.1(b)", "2.3.1(c)", "2.3.1(d)", "A.2.1", "A.2.2", "A.2.3", "A.3.1(i)", "A.3.1(ii)",
         "A.3.1(iii)", "A.3.2", "A.4.1", "A.4.2", "A.5.1", "A.5.2", "A.5.3", "A.5.4", "A.6", "4.2.1(a)",
         "4.2.1 (B.1)", "4.2.2 (4.17)", "4.2.2 (eps*)"]


def _ordered(results: list[Result]) -> list[Result]:
    return sorted(results, key=lambda r: ORDER.index(r.id))


# ---------------------------------------------------------------------------------------
# the kind of each condition (docs/verify.md, "Exit status")

NECESSARY = "necessary"  # failing it, the loop is unstable or the design breaks
SUFFICIENT = "sufficient-only"  # a bound of the proof: failing it, the loop may still work

# id -> (kind, why), in the order of ORDER. The closed-loop spectra are conditions too:
# SPECTRUM_KIND, with the ids of spectrum_id.
KIND: dict[str, tuple[str, str]] = {
    "2.3.1(a)": (NECESSARY, "a pole of f_ts in D means the tip reaches the sample (contact); det A_2 = 0 leaves (4.3) "
                 "undefined"),
    "2.3.1(b)": (NECESSARY, "without a_1(0) = a_2(0) = 0 the origin is not an equilibrium: the loop cannot regulate to it"),
    "2.3.1(c)": (SUFFICIENT, "zeros of a_1, a_2, p away from e = 0 weaken the cost's definiteness, not the loop; the "
                 "thesis' rank-1 p always has them"),
    "2.3.1(d)": (NECESSARY, "Q_z, R > 0 are needed for R^-1 and the stabilising Riccati solution P_f of the fast law"),
    "A.2.1": (SUFFICIENT, "positive definiteness of the running cost is needed by the optimality proof, not by "
              "stability; the thesis' rank-1 p violates it"),
    "A.2.2": (NECESSARY, "a_0(0) != 0 means the slow system has no equilibrium at the origin"),
    "A.2.3": (SUFFICIENT, "positivity of the slow running cost (A.5) is a step of the proof"),
    "A.3.1(i)": (SUFFICIENT, "the bounds c_1, c_2 of (A.6) are constants of the proof"),
    "A.3.1(ii)": (SUFFICIENT, "the growth bound c_3 of (A.8) is a constant of the proof"),
    "A.3.1(iii)": (SUFFICIENT, "the growth bound c_4 of (A.10) is a constant of the proof"),
    "A.3.2": (SUFFICIENT, "V_s(0) = 0 normalises the proof's Lyapunov function; it does not act on the loop"),
    "A.4.1": (SUFFICIENT, "the gradient bound c of (A.13) is a constant of the proof"),
    "A.4.2": (SUFFICIENT, "V_s = e'P_s e may fail to decrease while the slow loop is stable (it is, on z of the thesis "
              "model)"),
    "A.5.1": (SUFFICIENT, "the decrease rate alpha_2 of W is a constant of the proof; the fast loop's stability is "
              "checked by the spectra"),
    "A.5.2": (SUFFICIENT, "the interconnection bound b_1 of (A.21) is a constant of the proof"),
    "A.5.3": (SUFFICIENT, "the interconnection bound beta_1 of (A.24) is a constant of the proof"),
    "A.5.4": (SUFFICIENT, "the cost-difference bounds delta_1, delta_2 are constants of the proof"),
    "A.6": (SUFFICIENT, "dV_s/dt < 0 for the proof's V_s; another Lyapunov function may exist (the spectra decide)"),
    "4.2.1(a)": (NECESSARY, "A_0 not Hurwitz or (4.9) without a solution P_s > 0 leaves the slow law (4.10) undefined"),
    "4.2.1 (B.1)": (SUFFICIENT, "the constants k_1..k_4 of (4.11) are constants of the proof"),
    "4.2.2 (4.17)": (NECESSARY, "without rank 6 the fast subsystem is not controllable and P_f does not stabilise it"),
    "4.2.2 (eps*)": (SUFFICIENT, "eps* of the composite Lyapunov function is a conservative bound; the loop may be stable "
                     "above it (the spectra decide)"),
}
SPECTRUM_KIND = (NECESSARY, "a closed-loop spectrum not shown stable means the generated loop is unstable (or its "
                 "stability is not shown)")


def spectrum_id(scenario: str) -> str:
    """The condition id of a scenario's closed-loop spectrum, e.g. "spectrum (nonlinear)"."""
    return f"spectrum ({scenario})"


def kind(cid: str) -> tuple[str, str]:
    """(kind, reason) of a condition id: one of ORDER or a spectrum_id."""
    if cid in KIND:
        return KIND[cid]
    if cid.startswith("spectrum (") and cid.endswith(")"):
        return SPECTRUM_KIND
    raise KeyError(cid)
