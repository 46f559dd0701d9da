"""`afmgen verify --certify`: prove the z-axis bounds on the box by interval branch and bound.

On x and y (and on z for the terms without F_ts) every e-space bound is a ratio of
quadratic forms, decided exactly by ``afmgen.verify.conditions.exact_extremum``. On z, F_ts(e_1)
enters, and the sampled constant is only a search result. Here it is proved, or
refuted by a certified counterexample.

Every e-space term of the conditions is a quadratic form (or the norm of a linear map)
in xi = (e_1, e_2, F_ts): a_1, a_2 are linear in (e, F_ts), and so are s_0, u_s, z_s,
abar_0. With F_ts(e_1) = e_1 G(e_1), exact because f_ts(0) = 0 at the exact z_b
(z_b^6 = R_H/(30 A_H)), a ratio N/D becomes q_N(eta)/q_D(eta) with
eta = (e_1, e_2, e_1 G(e_1)), homogeneous of degree 0. So:

* away from the origin the box is covered by cartesian cells in (e_1, e_2);
* the square |v| <= delta around the origin (v = box-normalised e) is covered by polar
  cells (rho, phi): eta / rho = (w_1 cos phi, w_2 sin phi, w_1 cos phi G(w_1 rho cos
  phi)), regular at rho = 0;
* on each cell, q_N - c q_D (or c q_D - q_N) is enclosed in interval arithmetic with
  outward rounding (every operation widened by one ulp, numpy vectorised over cells);
  a cell is proved when its enclosure is >= 0, a counterexample when the value at its
  centre is certified < 0, and is split otherwise, up to a budget.

G(e_1) = -a sum_{j=0}^{7} g^(j-8) z_b^(-1-j) + b (g^-1 z_b^-2 + g^-2 z_b^-1), g = z_b + e_1,
a = R_H r_t/180, b = A_H r_t/6: each sum is monotone in g > 0, which gives a tight
enclosure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from afmgen.physics.model import Tip
from afmgen.physics.symbolic import z_b_exact

INF = np.inf
BUDGET = 400_000  # cell evaluations per bound
DELTA = 1e-2  # half-width of the polar square around the origin (box-normalised)


# ---------------------------------------------------------------------------------------
# vectorised intervals with outward rounding


def _out(lo, hi):
    return np.nextafter(lo, -INF), np.nextafter(hi, INF)


@dataclass
class I:
    lo: np.ndarray
    hi: np.ndarray

    @staticmethod
    def c(x, like):
        x = np.full_like(like, float(x))
        return I(x, x)

    def __add__(self, o):
        return I(*_out(self.lo + o.lo, self.hi + o.hi))

    def __sub__(self, o):
        return I(*_out(self.lo - o.hi, self.hi - o.lo))

    def __mul__(self, o):
        p = np.stack([self.lo * o.lo, self.lo * o.hi, self.hi * o.lo, self.hi * o.hi])
        return I(*_out(p.min(0), p.max(0)))

    def scale(self, k: float):
        a, b = self.lo * k, self.hi * k
        return I(*_out(np.minimum(a, b), np.maximum(a, b)))

    def sq(self):
        a, b = self.lo * self.lo, self.hi * self.hi
        lo = np.where((self.lo <= 0) & (self.hi >= 0), 0.0, np.minimum(a, b))
        return I(*_out(lo, np.maximum(a, b)))


def _cos(lo, hi):
    """Enclosure of cos on [lo, hi] (cells narrower than pi)."""
    a, b = np.cos(lo), np.cos(hi)
    mn, mx = np.minimum(a, b), np.maximum(a, b)
    k_max = np.floor(hi / (2 * np.pi))  # a maximum (2 k pi) inside?
    has_max = 2 * np.pi * k_max >= lo
    k_min = np.floor((hi - np.pi) / (2 * np.pi))
    has_min = 2 * np.pi * k_min + np.pi >= lo
    mx = np.where(has_max, 1.0, mx)
    mn = np.where(has_min, -1.0, mn)
    return I(np.maximum(mn - 2e-16, -1.0), np.minimum(mx + 2e-16, 1.0))


def _sin(lo, hi):
    return _cos(lo - np.pi / 2, hi - np.pi / 2)


def _G(e1: I, tip: Tip, z_b: float) -> I:
    """F_ts(e_1)/e_1 enclosed (monotone pieces, see the module docstring)."""
    a, b = tip.R_H * tip.r_t / 180, tip.A_H * tip.r_t / 6
    g_lo, g_hi = np.nextafter(z_b + e1.lo, -INF), np.nextafter(z_b + e1.hi, INF)

    def t1(g):  # -a sum g^(j-8) z^(-1-j): increasing in g
        return -a * sum(g ** (j - 8) * z_b ** (-1 - j) for j in range(8))

    def t2(g):  # b (g^-1 z^-2 + g^-2 z^-1): decreasing in g
        return b * (1 / (g * z_b**2) + 1 / (g**2 * z_b))

    lo = t1(g_lo) + t2(g_hi)
    hi = t1(g_hi) + t2(g_lo)
    w = 1e-13 * (np.abs(lo) + np.abs(hi))  # the float evaluation of the sums: well inside
    return I(lo - w, hi + w)


def exact_z_b(tip: Tip) -> float:
    """z_b from z_b^6 = R_H/(30 A_H), correctly rounded (60-digit root)."""
    exact = z_b_exact(Tip(A_H=sp.Rational(tip.A_H), R_H=sp.Rational(tip.R_H), r_t=sp.Rational(tip.r_t)))
    return float(sp.N(exact, 60))


# ---------------------------------------------------------------------------------------
# the bound


def quadratic3(expr: sp.Expr, e1, e2, F) -> np.ndarray | None:
    """The symmetric 3x3 H with expr = xi'H xi, xi = (e_1, e_2, F), or None."""
    ex = sp.expand(expr)
    if not ex.is_polynomial(e1, e2, F) or ex.free_symbols - {e1, e2, F}:
        return None
    poly = sp.Poly(ex, e1, e2, F)
    if any(sum(m) != 2 for m in poly.monoms()):
        return None
    H = np.zeros((3, 3))
    for m, c in zip(poly.monoms(), poly.coeffs()):
        idx = [i for i, k in enumerate(m) for _ in range(k)]
        i, j = idx
        if i == j:
            H[i, i] += float(c)
        else:
            H[i, j] += float(c) / 2
            H[j, i] += float(c) / 2
    return H


def _qform(H: np.ndarray, eta: list[I]) -> I:
    like = eta[0].lo
    acc = I.c(0.0, like)
    for i in range(3):
        if H[i, i] != 0:
            acc = acc + eta[i].sq().scale(H[i, i])
        for j in range(i + 1, 3):
            if H[i, j] != 0:
                acc = acc + (eta[i] * eta[j]).scale(2 * H[i, j])
    return acc


@dataclass
class Certificate:
    status: str  # "proved", "counterexample", "undecided"
    constant: float  # the constant proved (or refuted)
    cells: int
    point: tuple[float, float] | None = None  # counterexample (e_1 m, e_2 m/s)
    value: float | None = None  # certified upper end of the target there (< 0)


def certify(Hn: np.ndarray, Hd: np.ndarray, kind: str, constant: float, widths: tuple[float, float],
            tip: Tip, budget: int = BUDGET) -> Certificate:
    """Prove q_N >= c q_D (kind "inf") or q_N <= c q_D (kind "sup") on the box
    |e_1| <= w_1, |e_2| <= w_2 (z axis, F_ts = e_1 G(e_1)), or find a counterexample."""
    w1, w2 = widths
    z_b = exact_z_b(tip)
    sgn = 1.0 if kind == "inf" else -1.0

    def target(eta: list[I]) -> I:
        t = _qform(Hn, eta) - _qform(Hd, eta).scale(constant)
        return t if sgn > 0 else I(-t.hi, -t.lo)

    def eta_cart(v1: I, v2: I) -> list[I]:
        e1 = v1.scale(w1)
        return [e1, v2.scale(w2), e1 * _G(e1, tip, z_b)]

    def eta_polar(rho: I, phi: I) -> list[I]:
        c, s = _cos(phi.lo, phi.hi), _sin(phi.lo, phi.hi)
        e1 = (rho * c).scale(w1)
        cw = c.scale(w1)
        return [cw, s.scale(w2), cw * _G(e1, tip, z_b)]

    # cells: (kind, a_lo, a_hi, b_lo, b_hi); cartesian cells cover the box minus the
    # central square, polar cells the disk of radius DELTA sqrt(2) around it
    d = DELTA
    cart = [(-1, -d, -1, 1), (d, 1, -1, 1), (-d, d, -1, -d), (-d, d, d, 1)]
    queues = {"cart": np.array(cart, dtype=float), "polar": np.array([(0, d * np.sqrt(2), 0, 2 * np.pi)])}
    cells = 0
    while any(len(q) for q in queues.values()):
        for mode in ("polar", "cart"):
            q = queues[mode]
            if not len(q):
                continue
            if cells + len(q) > budget:
                return Certificate("undecided", constant, cells)
            cells += len(q)
            A, B = I(q[:, 0], q[:, 1]), I(q[:, 2], q[:, 3])
            eta = eta_polar(A, B) if mode == "polar" else eta_cart(A, B)
            t = target(eta)
            open_ = t.lo < 0
            if not open_.any():
                queues[mode] = q[:0]
                continue
            q = q[open_]
            ma, mb = (q[:, 0] + q[:, 1]) / 2, (q[:, 2] + q[:, 3]) / 2
            Ma, Mb = I(ma, ma), I(mb, mb)
            tm = target(eta_polar(Ma, Mb) if mode == "polar" else eta_cart(Ma, Mb))
            bad = tm.hi < 0
            if bad.any():
                k = int(np.argmax(bad))
                if mode == "polar":
                    e1, e2 = ma[k] * np.cos(mb[k]) * w1, ma[k] * np.sin(mb[k]) * w2
                else:
                    e1, e2 = ma[k] * w1, mb[k] * w2
                return Certificate("counterexample", constant, cells, (float(e1), float(e2)), float(tm.hi[k]))
            # split along the wider side (normalised; phi counts as rho_max * dphi)
            wa = q[:, 1] - q[:, 0]
            wb = (q[:, 3] - q[:, 2]) * (d * np.sqrt(2) if mode == "polar" else 1.0)
            along_a = wa >= wb
            left, right = q.copy(), q.copy()
            left[along_a, 1] = ma[along_a]
            right[along_a, 0] = ma[along_a]
            left[~along_a, 3] = mb[~along_a]
            right[~along_a, 2] = mb[~along_a]
            queues[mode] = np.concatenate([left, right])
    return Certificate("proved", constant, cells)


def ratio_at(Hn: np.ndarray, Hd: np.ndarray, point: tuple[float, float], tip: Tip, z_b: float) -> float:
    """q_N/q_D at a point (floats), with F_ts = e_1 G(e_1)."""
    e1, e2 = point
    g = _G(I(np.array([e1]), np.array([e1])), tip, z_b)
    xi = np.array([e1, e2, e1 * float((g.lo[0] + g.hi[0]) / 2)])
    return float(xi @ Hn @ xi / (xi @ Hd @ xi))
