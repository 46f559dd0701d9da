"""Closed-loop spectrum of every scenario, computed so that it can be trusted.

J is the exact Jacobian of the generated closed loop at the equilibrium (CasADi AD, the
``loop`` of the scenario's description, ``afmgen.design.describe``). Its entries span ~40 decades and LAPACK's backward-stable
``eig`` returns spurious unstable eigenvalues on the cascaded loop even after balancing
(+2.7e7 1/s where the loop is stable). Two methods that do not share arithmetic:

1. **extended precision**: QR eigenvalues of each axis block in 40-digit mpmath
   (``afmgen.design.stability.eigenvalues``);
2. **exact Routh-Hurwitz**: the characteristic polynomial of each axis block in exact
   rational arithmetic (the doubles of J are rationals), then Routh's array in
   fractions. It decides stability exactly, and the spectral abscissa (largest real
   part) is found by bisection on the shift sigma: p(s + sigma) is Hurwitz iff every
   eigenvalue has real part < sigma.

For output feedback on the x and y axes (no F_ts) the loop is linear and the separation
principle holds exactly: eig(J) = eig(state-feedback loop) + eig(observer error
dynamics), the latter the observer's Jacobian in its own states. It is checked.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import casadi as cs
import numpy as np
import scipy.linalg as sla
import sympy as sp
from sympy import QQ
from sympy.polys.matrices import DomainMatrix

from afmgen.cache import memo
from afmgen.design import stability
from afmgen.design.description import describe
from afmgen.physics.observers import estimates
from afmgen.modelfile.types import ModelFile
from afmgen.physics.model import Axis, axes_from_model, plant_rhs, to_sp_coordinates
from afmgen.physics.observers import Observer, observer_rhs

AXES = ("x", "y", "z")


def charpoly(M: np.ndarray) -> list[Fraction]:
    """Exact characteristic polynomial of a double matrix, highest power first."""
    n = M.shape[0]
    rows = [[QQ(Fraction(float(x)).numerator, Fraction(float(x)).denominator) for x in row] for row in M]
    cp = DomainMatrix(rows, (n, n), QQ).charpoly()
    return [Fraction(int(c.numerator), int(c.denominator)) for c in cp]


def _shift(c: list[Fraction], sigma: Fraction) -> list[Fraction]:
    """Coefficients of p(s + sigma) (Horner's Taylor shift), highest power first."""
    a = list(c)
    n = len(a) - 1
    for i in range(n):
        for j in range(1, n - i + 1):
            a[j] += sigma * a[j - 1]
    return a


def routh_unstable(c: list[Fraction]) -> int | None:
    """Number of roots with positive real part (sign changes in Routh's first column);
    None when a zero pivot makes the plain array inconclusive."""
    n = len(c) - 1
    r0, r1 = c[0::2], c[1::2]
    first = [r0[0]]
    prev, cur = r0, r1 + [Fraction(0)] * (len(r0) - len(r1))
    for _ in range(n):
        if cur[0] == 0:
            return None
        first.append(cur[0])
        nxt = [(cur[0] * prev[k + 1] - prev[0] * cur[k + 1]) / cur[0] if k + 1 < len(prev) and k + 1 < len(cur) else Fraction(0)
               for k in range(len(cur) - 1)]
        prev, cur = cur, nxt + [Fraction(0)]
        if len(first) == n + 1:
            break
    return sum(1 for a, b in zip(first, first[1:]) if (a > 0) != (b > 0))


def abscissa(c: list[Fraction], rel: float = 1e-9) -> float:
    """Largest real part of the roots of c, by bisection on the shift (exact Routh)."""
    n = len(c) - 1
    bound = 2 * max(abs(float(c[k] / c[0])) ** (1 / k) for k in range(1, n + 1))  # Fujiwara: every |root| < bound

    def right_of(sigma: float) -> bool:  # some root has real part > sigma
        for k in range(4):  # a zero pivot: move the shift a little (further each time)
            s = Fraction(sigma) if k == 0 else Fraction(sigma + (abs(sigma) + 1e-300) * 1e-12 * 4**k)
            n_right = routh_unstable(_shift(c, s))
            if n_right is not None:
                return n_right > 0
        raise ArithmeticError("Routh array inconclusive")

    lo, hi = -bound, bound
    while hi - lo > rel * max(abs(lo), abs(hi), 1e-300):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if right_of(mid) else (lo, mid)
    return (lo + hi) / 2


@dataclass
class AxisSpectrum:
    axis: str
    eig: np.ndarray  # 40-digit mpmath, as complex128
    max_re_mp: float
    max_re_routh: float
    unstable_routh: int  # exact count of roots with Re > 0
    max_re_lapack: float  # double eig of the balanced block: NOT trusted, shown for contrast
    sensitivity: float = 0.0  # largest shift of max Re when J's entries move by 4 ulps (the rounding J carries)
    verdict: str = ""  # "stable", "unstable" or "inconclusive" (methods disagree, or the sign is not robust)
    separation: float | None = None  # x/y output feedback: charpoly coefficient mismatch of the separation identity
    union_mismatch: float | None = None  # relative distance of eig(J) from eig(sf loop) + eig(error dynamics)


@dataclass
class Spectrum:
    scenario: str
    axes: list[AxisSpectrum]
    verdict: str  # "stable" when every axis is, "unstable" when one is, else "inconclusive"
    rk4_step: float
    time_scales: list[float]

    @property
    def stable(self) -> bool:
        return self.verdict == "stable"

    @property
    def max_re(self) -> tuple[float, float]:
        return max(a.max_re_mp for a in self.axes), max(a.max_re_routh for a in self.axes)


def observer_error_matrix(model: ModelFile, kind: str, axis: int) -> np.ndarray:
    """Jacobian of the observer's right-hand side in its own states (input and
    measurements held): the error dynamics when the observer's model matches the plant."""
    axes, _ = axes_from_model(model.plant)
    ob = Observer.from_model(model, kind)
    xh = cs.SX.sym("xh", ob.n)
    xt, xp, u = cs.SX.sym("xt"), cs.SX.sym("xp"), cs.SX.sym("u")
    f = cs.vertcat(*observer_rhs(axes[axis], ob, [xh[i] for i in range(ob.n)], xt, xp, u))
    return np.array(cs.evalf(cs.substitute(cs.jacobian(f, xh), cs.vertcat(xh, xt, xp, u), cs.DM.zeros(ob.n + 3))))


def _exact_axis(ax: Axis) -> Axis:
    return Axis(**{k: sp.Rational(float(getattr(ax, k))) for k in Axis.__dataclass_fields__})


def separation_exact(model: ModelFile, scenario: str, axis: int) -> float:
    """Separation principle on a lateral axis (F_ts = 0): the largest relative difference
    between the coefficients of charpoly(J) and of charpoly(state-feedback loop) x
    charpoly(observer error dynamics); 0 when they are identical.

    J is rebuilt from the model functions (plant (2.2), observer (5.8)/(5.12), estimates
    (5.9)) on the exact rationals of the model's doubles, with the control law as the
    double matrix K of the generated code (u = K [e; z; F_ts]). Exact rational arithmetic
    throughout, except that eps_h^rho of the cascade is irrational: there the arithmetic
    is 60-digit."""
    desc = describe(model, scenario)
    ax = _exact_axis(desc.axes[axis])
    ob = desc.observer
    eps_h = sp.Rational(ob.eps_h) if ob.rho == 1 else sp.Float(ob.eps_h, 60)
    ob = Observer(ob.kind, eps_h, tuple(map(sp.Rational, ob.alpha)), tuple(map(sp.Rational, ob.beta)),
                  ob.literal, sp.Rational(ob.rho))
    K = desc.law_gains
    k = [sp.Rational(float(K[axis, c])) for c in (axis, 3 + axis, 6 + axis, 9 + axis)]  # e_1, e_2, z_1, z_2
    x = sp.symbols("x_t v_t x_p v_p")
    xh = sp.symbols(f"xh0:{ob.n}")

    def law(e1, e2, z1, z2):
        return k[0] * e1 + k[1] * e2 + k[2] * z1 + k[3] * z2

    def plant(u):
        return sp.Matrix(plant_rhs(ax, *x, u, 0))

    e1, e2, z1, z2 = to_sp_coordinates(ax, *x)
    J_sf = plant(law(e1, e2, z1, z2)).jacobian(x)
    he1, he2, hz1, hz2, _ = estimates(ax, ob, xh, 0, 0)
    u = law(he1, he2, hz1, hz2)
    f = sp.Matrix.vstack(plant(u), sp.Matrix(observer_rhs(ax, ob, xh, x[0], x[2], u)))
    J = f.jacobian(list(x) + list(xh))
    A_e = sp.Matrix(observer_rhs(ax, ob, xh, x[0], x[2], sp.Symbol("u"))).jacobian(xh)
    s = sp.Symbol("s")
    lhs = sp.Poly(J.charpoly(s).as_expr(), s).all_coeffs()
    rhs = sp.Poly(sp.expand(J_sf.charpoly(s).as_expr() * A_e.charpoly(s).as_expr()), s).all_coeffs()
    if len(lhs) != len(rhs):
        return float("inf")
    return float(max(abs(a - b) / max(abs(a), abs(b), 1e-300) for a, b in zip(lhs, rhs)))


def _match(a: np.ndarray, b: np.ndarray) -> float:
    """Largest relative distance from each of a to its nearest unused element of b."""
    b = list(b)
    worst = 0.0
    for x in sorted(a, key=lambda z: -abs(z)):
        k = int(np.argmin([abs(x - y) for y in b]))
        worst = max(worst, abs(x - b[k]) / abs(x))
        b.pop(k)
    return worst


def _time_scales(ev: np.ndarray) -> list[float]:
    """Gaps > 10x between consecutive |lambda| (sorted): the time-scale separations."""
    m = np.sort(np.abs(ev))
    return [float(m[i + 1] / m[i]) for i in range(len(m) - 1) if m[i] > 0 and m[i + 1] / m[i] > 10]


def _axis_verdict(ax: AxisSpectrum) -> str:
    """Both methods must agree (to 1e-6 of the abscissa) and the sign must survive the
    perturbation test; otherwise the double Jacobian cannot decide."""
    mp_, rh = ax.max_re_mp, ax.max_re_routh
    agree = np.isfinite(rh) and abs(mp_ - rh) <= 1e-6 * abs(mp_)
    robust = ax.sensitivity < 0.5 * abs(mp_)
    if agree and robust and ax.unstable_routh == 0 and mp_ < 0:
        return "stable"
    if agree and robust and ax.unstable_routh is not None and ax.unstable_routh > 0 and mp_ > 0:
        return "unstable"
    return "inconclusive"


PERTURBATION = 4 * 2.0**-53  # relative; J's entries are rounded doubles of AD products


def _sensitivity(Jb: np.ndarray, max_re: float) -> float:
    """Largest shift of max Re over two random relative perturbations of J's entries by
    PERTURBATION (signs random): how far J's own rounding can move the verdict."""
    rng = np.random.default_rng(0)
    shifts = []
    for _ in range(2):
        Jp = Jb * (1 + PERTURBATION * rng.choice([-1.0, 1.0], Jb.shape))
        shifts.append(abs(float(stability.eigenvalues(Jp)[0].real.max()) - max_re))
    return max(shifts)


def _abscissa_or_nan(cp) -> float:
    try:
        return abscissa(cp)
    except ArithmeticError:
        return float("nan")


_LOOPS = memo("afmgen.verify.spectrum.loops")  # (model sha256, scenario) -> (Loop, eigenvalues)


def _loop(model: ModelFile, scenario: str):
    """(Loop, per-axis 40-digit eigenvalues) of a scenario's loop, computed once per
    model and scenario (the observer scenarios reuse their state-feedback loop's)."""
    key = (model.sha256, scenario)
    if key not in _LOOPS:
        st = describe(model, scenario).loop
        _LOOPS[key] = (st, stability.eigenvalues(st.J))
    return _LOOPS[key]


def spectrum(model: ModelFile, scenario: str) -> Spectrum:
    st, eigs = _loop(model, scenario)
    J = st.J
    blocks = stability.axis_blocks(J)
    sf = None
    if st.observer:  # the state-feedback loop of the same controller, for the separation check
        ctrl = model.scenarios[scenario].controller
        names = [n for n, s in model.scenarios.items() if s.controller == ctrl and s.observer is None]
        sf = _loop(model, names[0])[1] if names else None
    out = []
    for a, idx in enumerate(blocks):
        Jb = J[np.ix_(idx, idx)]
        cp = charpoly(Jb)
        bal = sla.matrix_balance(Jb)[0]
        max_re = float(eigs[a].real.max())
        ax = AxisSpectrum(AXES[a] if len(blocks) == 3 else "all", eigs[a], max_re, _abscissa_or_nan(cp),
                          routh_unstable(cp), float(np.linalg.eigvals(bal).real.max()), _sensitivity(Jb, max_re))
        ax.verdict = _axis_verdict(ax)
        if sf is not None and len(blocks) == 3 and a < 2:
            err = stability.eigenvalues(observer_error_matrix(model, st.observer, a))[0]
            ax.union_mismatch = _match(eigs[a], np.concatenate([sf[a], err]))
            ax.separation = separation_exact(model, scenario, a)
        out.append(ax)
    verdicts = {x.verdict for x in out}
    verdict = "stable" if verdicts == {"stable"} else "unstable" if "unstable" in verdicts else "inconclusive"
    return Spectrum(scenario, out, verdict, stability.largest_stable_step(J, st.L, "rk4"),
                    _time_scales(np.concatenate(eigs)))
