"""Riccati and Lyapunov solutions accurate to the last digit of double precision.

The AFM blocks span more than 20 orders of magnitude (e.g. sigma_z1 ~ 5e11 1/s^2 against
weights of 1e-4), and LAPACK's Schur-based CARE solver loses up to seven digits on them
(the z_1 gain of (3.25) comes out 0.4 % off). We therefore take scipy's solution as the
starting point and refine it by Newton-Kleinman iterations in extended precision
(mpmath, 50 digits), solving each Lyapunov step exactly through its Kronecker form. The
residuals reported are evaluated in extended precision on the returned double matrices.
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import scipy.linalg as sla

from afmgen.errors import InputError

_DPS = 50


def _mp(a) -> mp.matrix:
    return mp.matrix(np.asarray(a, dtype=float).tolist())


def _to_np(m: mp.matrix) -> np.ndarray:
    return np.array([[float(m[i, j]) for j in range(m.cols)] for i in range(m.rows)])


def _lyap_mp(Ac: mp.matrix, C: mp.matrix) -> mp.matrix:
    """X with Ac' X + X Ac + C = 0, by the Kronecker form (exact up to mp precision)."""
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


def lyap(A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Symmetric P with P A + A' P + Q = 0, e.g. (4.9) with Q = Q_e."""
    with mp.workdps(_DPS):
        return _to_np(_lyap_mp(_mp(A), _mp(Q)))


def care(A, B, Q, R, S=None, iterations: int = 12) -> np.ndarray:
    """Stabilising P of A'P + PA - (PB + S) R^-1 (B'P + S') + Q = 0."""
    A, B, Q, R = (np.asarray(m, dtype=float) for m in (A, B, Q, R))
    S = np.zeros_like(B) if S is None else np.asarray(S, dtype=float)
    try:
        P0 = sla.solve_continuous_are(A, B, Q, R, s=S)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise InputError(f"design: Riccati equation has no stabilising solution ({exc})") from None
    with mp.workdps(_DPS):
        Am, Bm, Qm, Rm, Sm = (_mp(m) for m in (A, B, Q, R, S))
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
                break
        return _to_np(P)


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
