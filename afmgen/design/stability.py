"""Spectrum and step-size stability of a scenario's linearised closed loop.

J is the closed loop's Jacobian at the equilibrium (CasADi AD, stored in design.json);
L is the part the IMEX method treats implicitly. These matrices span ~40 decades, and
double-precision ``eig`` returns spurious unstable eigenvalues on them (the cascaded loop
shows +2.7e7 1/s where the true spectrum is stable). So:

* the loop is split into its three decoupled axes (checked: the off-axis blocks of J and
  L are exactly zero), identical blocks are computed once;
* eigenvalues are computed in 40-digit arithmetic (mpmath);
* for the explicit Runge-Kutta methods one step on w' = J w multiplies each eigen-
  component by R(h lambda), R the method's stability polynomial, so h is stable iff
  |R(h lambda_i)| <= 1 for all i;
* for IMEX the step is the linear map S(h) built from the tableau with J split into L
  (implicit) and J - L (explicit); h is stable iff the spectral radius of S(h) is <= 1,
  also computed in 40 digits.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from afmgen.modelfile.tableaux import IMEX_DELTA, IMEX_GAMMA, INTEGRATORS

_DPS = 40
_TABLEAU = {m.name: m for m in INTEGRATORS}


def axis_blocks(J: np.ndarray, L: np.ndarray | None = None) -> list[list[int]]:
    """Index sets of the three axes (components are ordered x, y, z), or one set of all
    indices when the axes are coupled."""
    n = J.shape[0]
    blocks = [list(range(a, n, 3)) for a in range(3)]
    mats = [J] + ([L] if L is not None else [])
    for M in mats:
        for a in range(3):
            for b in range(3):
                if a != b and np.any(M[np.ix_(blocks[a], blocks[b])] != 0):
                    return [list(range(n))]
    return blocks


def _unique_blocks(J, L):
    seen, out = set(), []
    for idx in axis_blocks(J, L):
        Jb, Lb = J[np.ix_(idx, idx)], L[np.ix_(idx, idx)]
        key = (Jb.tobytes(), Lb.tobytes())
        if key not in seen:
            seen.add(key)
            out.append((idx, Jb, Lb))
    return out


def eigenvalues(J: np.ndarray) -> list[np.ndarray]:
    """Eigenvalues of J per axis block (x, y, z), in extended precision, as complex128."""
    import mpmath as mp  # noqa: PLC0415  (a run from the caches needs axis_blocks alone)

    out = []
    with mp.workdps(_DPS):
        for idx in axis_blocks(J):
            M = mp.matrix(J[np.ix_(idx, idx)].tolist())
            ev = [M[0, 0]] if M.rows == 1 else mp.eig(M, left=False, right=False)
            out.append(np.array(sorted((complex(e) for e in ev), key=lambda z: z.real)))
    return out


def abscissa(J: np.ndarray) -> float:
    """The spectral abscissa of J [1/s]: the largest real part of its eigenvalues."""
    return max(float(ev.real.max()) for ev in eigenvalues(J))


def stability_polynomial(method: str, z: complex) -> complex:
    """R(z) of an explicit tableau: one step of y' = lambda y multiplies y by R(h lambda)."""
    tab = _TABLEAU[method]
    k = []
    for s in range(len(tab.c)):
        y = 1 + z * sum(complex(Fraction(a)) * k[j] for j, a in enumerate(tab.a[s])) if s else 1
        k.append(y)
    return 1 + z * sum(complex(Fraction(b)) * k[j] for j, b in enumerate(tab.b))


def _imex_radius(Jb, Lb, h: float) -> float:
    import mpmath as mp  # noqa: PLC0415

    I = mp.eye(Jb.rows)
    h = mp.mpf(h)
    E = Jb - Lb
    Minv = mp.inverse(I - h * IMEX_GAMMA * Lb)
    Y2 = Minv * (I + h * IMEX_GAMMA * E)
    S = Minv * (I + h * (IMEX_DELTA * E + (1 - IMEX_DELTA) * E * Y2) + h * (1 - IMEX_GAMMA) * Lb * Y2)
    if S.rows == 1:
        return float(abs(S[0, 0]))
    return float(max(abs(e) for e in mp.eig(S, left=False, right=False)))


def spectral_radius(J: np.ndarray, L: np.ndarray, method: str, h: float) -> float:
    """Largest |amplification| of one step of size h on the linearised loop."""
    import mpmath as mp  # noqa: PLC0415

    if method != "imex":
        return max(abs(stability_polynomial(method, h * lam)) for ev in eigenvalues(J) for lam in ev)
    with mp.workdps(_DPS):
        return max(_imex_radius(mp.matrix(Jb.tolist()), mp.matrix(Lb.tolist()), h) for _, Jb, Lb in _unique_blocks(J, L))


def largest_stable_step(J: np.ndarray, L: np.ndarray, method: str, h_min: float = 1e-13, h_max: float = 1e-5,
                        decaying: bool = False) -> float:
    """Largest h such that the steps on a log grid from h_min up to h are all stable,
    refined by bisection (relative precision ~1e-3); 0 if h_min is already unstable.
    ``decaying`` (explicit methods): over the eigenvalues with a negative real part only,
    inf if there are none (the step bound of a loop that grows at the equilibrium)."""
    import mpmath as mp  # noqa: PLC0415

    tol = 1e-12
    if method != "imex":
        lams = np.concatenate(eigenvalues(J))
        if decaying:
            lams = lams[lams.real < 0.0]
            if not len(lams):
                return float("inf")

        def stable(h):
            return max(abs(stability_polynomial(method, h * lam)) for lam in lams) <= 1 + tol

    else:
        blocks = _unique_blocks(J, L)
        with mp.workdps(_DPS):
            mats = [(mp.matrix(Jb.tolist()), mp.matrix(Lb.tolist())) for _, Jb, Lb in blocks]

        def stable(h):
            with mp.workdps(_DPS):
                return all(_imex_radius(Jm, Lm, h) <= 1 + tol for Jm, Lm in mats)

    return largest_stable(stable, h_min, h_max)


def largest_stable(stable, h_min: float, h_max: float, rel: float = 1.001, n_grid: int = 25) -> float:
    """Largest h with ``stable`` true on a log grid of n_grid points from h_min up to h,
    refined by bisection to the ratio ``rel``; 0 if h_min is unstable, h_max if all are stable."""
    import mpmath as mp  # noqa: PLC0415

    with mp.workdps(_DPS):  # the grid rounded once from mpmath (numpy's vectorised power differs between CPUs)
        ratio = mp.mpf(h_max) / mp.mpf(h_min)
        grid = [float(mp.mpf(h_min) * ratio ** (mp.mpf(k) / (n_grid - 1))) for k in range(n_grid)]
    if not stable(grid[0]):
        return 0.0
    lo, hi = grid[0], None
    for h in grid[1:]:
        if not stable(h):
            hi = h
            break
        lo = h
    if hi is None:
        return float(h_max)
    while hi / lo > rel:
        mid = float(np.sqrt(lo * hi))
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return float(lo)
