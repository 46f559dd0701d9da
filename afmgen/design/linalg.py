"""Riccati and Lyapunov solutions accurate to the last digit of double precision.

The AFM blocks span more than 20 orders of magnitude (e.g. sigma_z1 ~ 5e11 1/s^2 against
weights of 1e-4), and LAPACK's Schur-based CARE solver loses up to seven digits on them
(the z_1 gain of (3.25) comes out 0.4 % off). We therefore take scipy's solution as the
starting point and refine it by Newton-Kleinman iterations in extended precision
(mpmath, 50 digits). The residuals reported are evaluated in extended precision on the
returned double matrices.

Each Newton step is a Lyapunov equation Ac' X + X Ac + C = 0, solved to extended
precision by iterative refinement: the residual is evaluated in mpmath (a few small
matrix products) and the correction solved in double through the Kronecker form of the
balanced equation (LAPACK LU, factored once per equation), until the correction is below
1e-30 of every entry it changes. Each step gains 13 to 16 digits on the design blocks,
so three or four steps reach the 50-digit solution that an exact solve in mpmath gives,
and the double matrices returned are the exact solve's, bit for bit. Before that the equation is split into the
independent blocks of its sparsity pattern (the three decoupled axes): each block is
refined on its own (smaller residuals and solves), and the entries between blocks are
exact zeros by construction, as in the exact solve, whatever the double solver would
have made of them. Where the refinement cannot be trusted (eigenvalues of Ac summing to
nearly zero, i.e. a nearly singular equation; data that do not fit in double) or does
not converge in a few steps, the previous exact solve is used: the n^2 x n^2 Kronecker
form solved by LU in mpmath, which is also what reports a singular equation. That solve
costs O(n^6) operations in pure-Python mpmath (about 0.25 s of a nonlinear design,
nearly all of it); a refinement step costs O(m^3) mpmath operations for a block of size
m, its double solve (the m^2 x m^2 Kronecker form, LU) being negligible at these sizes.
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import scipy.linalg as sla

from afmgen.errors import InputError

_DPS = 50
_REFINE_TOL = 1e-30  # a correction this small (relative, per entry) leaves an error ~1e-45
_REFINE_STEPS = 6  # three or four suffice on the design blocks; more means the double solve is too poor
_SEPARATION = 1e-6  # |l_i + l_j| below this fraction of |l_i| + |l_j|: (nearly) singular, solve exactly


def _mp(a) -> mp.matrix:
    return mp.matrix(np.asarray(a, dtype=float).tolist())


def _to_np(m: mp.matrix) -> np.ndarray:
    return np.array([[float(m[i, j]) for j in range(m.cols)] for i in range(m.rows)])


def _lyap_kron(Ac: mp.matrix, C: mp.matrix) -> mp.matrix:
    """X with Ac' X + X Ac + C = 0, by the Kronecker form (exact up to mp precision): the
    fallback of the refinement, and where a singular equation is found (a zero pivot)."""
    n = Ac.rows
    M = mp.zeros(n * n, n * n)
    for i in range(n):
        for j in range(n):
            row = i * n + j
            for k in range(n):
                if Ac[k, i] != 0:
                    M[row, k * n + j] += Ac[k, i]
                if Ac[k, j] != 0:
                    M[row, i * n + k] += Ac[k, j]
    rhs = mp.matrix([-C[i, j] for i in range(n) for j in range(n)])
    try:
        x = mp.lu_solve(M, rhs)
    except ZeroDivisionError:
        raise InputError(
            "design: Lyapunov equation is singular (the closed loop has eigenvalues summing to zero, "
            "e.g. an undamped axis with c_t = c_p = 0)"
        ) from None
    X = mp.matrix(n, n)
    for i in range(n):
        for j in range(n):
            X[i, j] = (x[i * n + j] + x[j * n + i]) / 2
    return X


def _components(a: list, c: list) -> list[list[int]]:
    """Index sets of the independent blocks of Ac' X + X Ac + C = 0: the connected
    components of the pattern of Ac + Ac' + C + C'. X is zero outside their diagonal
    blocks (when the equation is regular)."""
    n = len(a)
    root = list(range(n))

    def find(i: int) -> int:
        while root[i] != i:
            i = root[i]
        return i

    for i in range(n):
        for j in range(n):
            if i != j and (a[i][j] != 0 or c[i][j] != 0):
                ri, rj = find(i), find(j)
                root[max(ri, rj)] = min(ri, rj)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    return list(groups.values())


class _Block:
    """One block's equation a' X + X a + c = 0 (a, c lists of mpf) and, in double, its
    balanced form: a_hat = S^-1 a S, X_hat = S X S, c_hat = S c S with S = diag(s),
    s powers of 2 (an exact scaling). It evens the entries out: on the design blocks the
    condition number of the Kronecker form drops from ~1e16 to ~1e2, so each double
    correction is good to ~1e-14 instead of barely at all. Also the eigenvalues of a
    (NaN where the block does not fit in double)."""

    def __init__(self, a: list, c: list):
        self.a, self.c = a, c
        af = np.array([[float(v) for v in row] for row in a])
        self.eig = np.full(len(a), np.nan)
        if np.all(np.isfinite(af)):
            _, (s, _) = sla.matrix_balance(af, permute=False, separate=True)
            self.ah, self.ss = af * s[None, :] / s[:, None], np.outer(s, s)
            try:
                self.eig = np.linalg.eigvals(self.ah)
            except np.linalg.LinAlgError:
                pass

    def solve(self) -> list | None:
        """X to extended precision by iterative refinement, None if it does not converge.
        Called once the eigenvalues have shown the equation regular (no LU of a singular form)."""
        a, c, m = self.a, self.c, len(self.a)
        eye = np.eye(m)
        lu = sla.lu_factor(np.kron(self.ah.T, eye) + np.kron(eye, self.ah.T), check_finite=False)
        X = [[mp.mpf(0)] * m for _ in range(m)]
        for _ in range(_REFINE_STEPS):
            res = np.array([[float(mp.fsum([c[i][j]] + [a[k][i] * X[k][j] + X[i][k] * a[k][j] for k in range(m)]))
                             for j in range(m)] for i in range(m)])
            d = sla.lu_solve(lu, -(res * self.ss).ravel(), check_finite=False).reshape(m, m) / self.ss
            if not np.all(np.isfinite(d)):
                return None
            done = True
            for i in range(m):
                for j in range(m):
                    X[i][j] += d[i, j]
                    done = done and abs(d[i, j]) <= _REFINE_TOL * abs(X[i][j])
            if done:
                return X
        return None


def _lyap_mp(Ac: mp.matrix, C: mp.matrix) -> mp.matrix:
    """X with Ac' X + X Ac + C = 0 to mp precision, symmetrised: per independent block by
    iterative refinement, the exact Kronecker solve where that is not safe (see above)."""
    n = Ac.rows
    a, c = Ac.tolist(), C.tolist()
    if not all(mp.isfinite(v) for row in a + c for v in row):
        return _lyap_kron(Ac, C)
    blocks = []
    for idx in _components(a, c):
        blocks.append((idx, _Block([[a[i][j] for j in idx] for i in idx], [[c[i][j] for j in idx] for i in idx])))
    # the equation (and each block's, and each pair of blocks' between them) is singular
    # where two eigenvalues of Ac sum to zero: keep the exact solve for those (it says so)
    ev = np.concatenate([b.eig for _, b in blocks])
    if not np.all(np.isfinite(ev)) or np.any(np.abs(ev[:, None] + ev[None, :]) <= _SEPARATION * (np.abs(ev)[:, None] + np.abs(ev)[None, :])):
        return _lyap_kron(Ac, C)
    X = mp.zeros(n, n)
    for idx, b in blocks:
        Xb = b.solve()
        if Xb is None:
            return _lyap_kron(Ac, C)
        for p, i in enumerate(idx):
            for q, j in enumerate(idx):
                X[i, j] = (Xb[p][q] + Xb[q][p]) / 2
    return X


def _as_mp(a) -> mp.matrix:
    return a if isinstance(a, mp.matrix) else _mp(a)


def lyap_mp(A, Q) -> mp.matrix:
    """Symmetric P with P A + A' P + Q = 0, e.g. (4.9) with Q = Q_e, as an mpmath matrix
    (``_DPS`` digits); A, Q as mpmath matrices or doubles (taken exactly)."""
    with mp.workdps(_DPS):
        return _lyap_mp(_as_mp(A), _as_mp(Q))


def lyap(A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """:func:`lyap_mp` rounded to double once."""
    with mp.workdps(_DPS):
        return _to_np(lyap_mp(A, Q))


def care_mp(A, B, Q, R, S=None, iterations: int = 12) -> mp.matrix:
    """Stabilising P of A'P + PA - (PB + S) R^-1 (B'P + S') + Q = 0 as an mpmath matrix
    (``_DPS`` digits); the data as mpmath matrices or doubles (taken exactly).

    scipy's Schur solution (on the data rounded to double) is only the start of the
    Newton-Kleinman iteration, which converges to the exact solution whatever the start,
    so the result does not depend on the LAPACK that found the start."""
    with mp.workdps(_DPS):
        Am, Bm, Qm, Rm = (_as_mp(m) for m in (A, B, Q, R))
        Sm = mp.zeros(Bm.rows, Bm.cols) if S is None else _as_mp(S)
        try:
            P0 = sla.solve_continuous_are(*(_to_np(m) for m in (Am, Bm, Qm, Rm)), s=_to_np(Sm))
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise InputError(f"design: Riccati equation has no stabilising solution ({exc})") from None
        Ri = mp.inverse(Rm)
        At = Am - Bm * Ri * Sm.T  # remove the cross term
        Qt = Qm - Sm * Ri * Sm.T
        P = _mp(0.5 * (P0 + P0.T))
        for _ in range(iterations):
            K = Ri * Bm.T * P
            Ac = At - Bm * K
            P_new = _lyap_mp(Ac, Qt + K.T * Rm * K)
            delta = mp.mnorm(P_new - P, 1) / mp.mnorm(P_new, 1)
            P = P_new
            if delta < mp.mpf(10) ** (-30):
                return P
        # an unconverged iterate would still carry the start's (machine-dependent) digits
        raise InputError(f"design: the Riccati solution did not converge in {iterations} Newton steps "
                         f"(last relative change {float(delta):.1e}); the weights or the plant are too badly scaled")


def care(A, B, Q, R, S=None, iterations: int = 12) -> np.ndarray:
    """:func:`care_mp` rounded to double once."""
    with mp.workdps(_DPS):
        return _to_np(care_mp(A, B, Q, R, S, iterations))


def care_residual(P, A, B, Q, R, S=None) -> float:
    """Relative residual ||A'P + PA - (PB+S)R^-1(B'P+S') + Q|| / sum of the terms' norms,
    evaluated in extended precision on the double matrix P."""
    S = np.zeros_like(np.asarray(B, dtype=float)) if S is None else S
    with mp.workdps(_DPS):
        Pm, Am, Bm, Qm, Rm, Sm = (_mp(m) for m in (P, A, B, Q, R, S))
        PBS = Pm * Bm + Sm
        terms = [Am.T * Pm, Pm * Am, PBS * mp.inverse(Rm) * PBS.T, Qm]
        res = terms[0] + terms[1] - terms[2] + terms[3]
        return float(mp.mnorm(res, "f") / sum(mp.mnorm(t, "f") for t in terms))


def lyap_residual(P, A, Q) -> float:
    """Relative residual of P A + A' P + Q = 0, in extended precision."""
    with mp.workdps(_DPS):
        Pm, Am, Qm = (_mp(m) for m in (P, A, Q))
        terms = [Pm * Am, Am.T * Pm, Qm]
        return float(mp.mnorm(terms[0] + terms[1] + terms[2], "f") / sum(mp.mnorm(t, "f") for t in terms))
