"""Matrix functions of the exponential integrator, exactly: e^{hA} and phi_1, phi_2, phi_3
(hA) on a dyadic ladder of steps h = span 2^-l, computed in mpmath's arithmetic on integer
matrices and rounded to double once (the same bits on every machine). The run stage
(``afmgen.run.adaptive``) assembles the ETD3 tables from them and caches them.

:func:`ladder` is the one entry point; the rest are the integer-matrix operations it is
built from (see the comment below).
"""

from __future__ import annotations

import math

import numpy as np

from afmgen import exact

_DPS = 34  # decimal digits of the tables' computation (mpmath's precision), rounded to double at the end
_PREC = 116  # bits: mpmath.libmp.dps_to_prec(_DPS), the significand of mpmath's numbers at _DPS digits (tested)
_TAYLOR_TERMS = 24  # of phi_k(Z) at the finest level, where ||Z|| <= 0.05 (balanced); those that cannot count are skipped
_WIDE = 600  # bits: a matrix whose integers are longer goes on in mpmath's raw numbers (below)
_BIG = 1 << 62

# The ladder is computed with mpmath's arithmetic at _PREC bits, operation by operation, but
# on whole matrices of Python integers instead of mpmath's matrix class, whose time (30 ms
# for a 4 x 4 block, 200 ms for 9 x 9) goes to __getitem__/__setitem__ and one fdot call
# per entry rather than to the arithmetic. A matrix is (M, e, w): the exact value M 2^e,
# M an object array of ints (each entry a _PREC-bit float, the power of two common to all
# taken out), w >= the bit length of its entries. A product is one numpy matmul of ints
# (exact) and one rounding pass. mpmath rounds every operation once, to nearest with ties
# to even: fdot sums the exact products and rounds the sum, mpf_add and mpf_div are
# correctly rounded, a division by 2, 4, 8 is exact. So are these, and the tables are those
# of mpmath's matrices bit for bit, but for one corner: mpf_sum drops a term lying more
# than 2 _PREC bits below the last bit of the running sum (or the sum lying that far below
# a term), where the exact sum rounds differently only at an exact tie or if the kept
# terms cancel. Such gaps need entries hundreds of bits apart, as on the top levels of a
# stiff block whose fast modes have decayed to e^-5000 and below: where a matrix spreads
# over more than _WIDE bits (its integers would grow without bound), the ladder goes on in
# mpmath's raw numbers, mpf_sum included.


def _rounded(flat: list, e: int, shape: tuple) -> tuple:
    """The exact values flat 2^e, each rounded to _PREC bits (to nearest, ties to even:
    mpmath's round_nearest), as a matrix (M, e, w)."""
    out = []
    w = 0
    cut = _BIG  # bits cut off every entry: taken out of M as a common power of two
    for c in flat:
        b = c.bit_length()
        if b > _PREC:
            s = b - _PREC
            # half up, or down when the kept part is even; floor shifts make it symmetric for c < 0
            c = (c + (1 << (s - 1)) - 1 + ((c >> s) & 1)) >> s << s
            if s < cut:
                cut = s
        elif b:
            cut = 0
        if b > w:
            w = b
        out.append(c)
    M = np.array(out, dtype=object).reshape(shape)
    if 0 < cut < _BIG:
        M = M >> cut
        e += cut
        w -= cut
    return M, e, w + 1  # + 1: a rounding up to a power of two


def _mul(X: tuple, Y: tuple) -> tuple:
    """X Y, as mpmath's matrix product (fdot: the exact sum of the products, rounded)."""
    if max(X[2], Y[2]) > _WIDE:
        Z = _raw_mul(_raw(X), _raw(Y))
        e = min((x[2] for row in Z for x in row if x[1]), default=0)
        return _rounded([(-x[1] if x[0] else x[1]) << (x[2] - e) for row in Z for x in row], e, X[0].shape)
    return _rounded((X[0] @ Y[0]).ravel().tolist(), X[1] + Y[1], X[0].shape)


def _add(X: tuple, Y: tuple) -> tuple:
    """X + Y (mpf_add entry by entry)."""
    e = min(X[1], Y[1])
    return _rounded(((X[0] << (X[1] - e)) + (Y[0] << (Y[1] - e))).ravel().tolist(), e, X[0].shape)


def _half(X: tuple, k: int) -> tuple:
    """X / 2^k (exact)."""
    return X[0], X[1] - k, X[2]


def _plus_one(X: tuple) -> tuple:
    """X + I: only the diagonal changes (mpf_add x + 0 is x)."""
    M, e, w = X
    if e > 0:
        M, e, w = M << e, 0, w + e
    M = M.copy()
    one = 1 << -e
    for i in range(M.shape[0]):
        c = M[i, i] + one
        b = c.bit_length()
        s = b - _PREC
        if s > 0:
            c = (c + (1 << (s - 1)) - 1 + ((c >> s) & 1)) >> s << s  # as in _rounded
        M[i, i] = c
        w = max(w, b + 1)
    return M, e, w


def _div(X: tuple, f: int) -> tuple:
    """X / f, f an integer (mpf_div entry by entry): the quotient to _PREC + 2 bits or more,
    and one bit more, set when the remainder is not zero (the value then lies strictly
    between two neighbours that are not a tie of the rounding)."""
    M, e, _ = X
    flat = M.ravel().tolist()
    nz = [c.bit_length() for c in flat if c]
    if not nz:
        return X
    s = max(0, _PREC + 3 + f.bit_length() - min(nz))
    out = []
    for c in flat:
        q, r = divmod(c << s, f)  # c 2^s / f = q + r / f, 0 <= r < f
        out.append(2 * q + 1 if r else 2 * q)
    return _rounded(out, e - s - 1, M.shape)


def _doubles(Xs: list) -> np.ndarray:
    """The matrices Xs (w <= _WIDE) rounded to double as mpmath's float() does (to 53 bits,
    to nearest, then ldexp: float() of an int below 2^1024 is correctly rounded), stacked."""
    return np.ldexp(np.stack([X[0] for X in Xs]).astype(float), np.array([X[1] for X in Xs])[:, None, None])


def _exact(X: np.ndarray) -> tuple:
    """A matrix of doubles, exactly."""
    parts = [math.frexp(float(x)) for x in X.ravel()]
    e = min((p[1] for p in parts if p[0]), default=0) - 53
    return _rounded([int(m * 2.0**53) << (x - 53 - e) if m else 0 for m, x in parts], e, X.shape)


def _log2_bound(X: tuple) -> np.ndarray:
    """b with 2^(b-1) <= |X| < 2^b entry by entry (-inf where X is 0)."""
    M, e, _ = X
    b = np.array([c.bit_length() for c in M.ravel().tolist()], dtype=float).reshape(M.shape)
    b[b == 0] = -np.inf
    return b + e


def _negligible(BP: np.ndarray, f: int, BS: np.ndarray) -> bool:
    """Whether t = P / f, |P| < 2^BP, leaves the sum S (2^(BS-1) <= |S| < 2^BS) as it is:
    |t| <= 2^(BP - bits(f) + 1), and S + t rounds to S when |t| is below a quarter of S's
    last bit, 2^(BS - _PREC - 2) (also when S is a power of two); where S is 0, P must be."""
    return bool(np.all(BP - f.bit_length() + 1 <= BS - _PREC - 3))


def _raw(X: tuple) -> list:
    """X as rows of raw mpf (sign, odd mantissa, exponent, bit count)."""
    from mpmath.libmp import fzero  # noqa: PLC0415  (mpmath only where a table is computed)

    rows = []
    for row in X[0].tolist():
        out = []
        for c in row:
            if c:
                t = (c & -c).bit_length() - 1
                a = (-c if c < 0 else c) >> t
                out.append((int(c < 0), a, X[1] + t, a.bit_length()))
            else:
                out.append(fzero)
        rows.append(out)
    return rows


def _raw_mul(X: list, Y: list) -> list:
    from mpmath.libmp import mpf_mul, mpf_sum, round_nearest  # noqa: PLC0415

    cols = list(zip(*Y))
    return [[mpf_sum([mpf_mul(a, b) for a, b in zip(row, col)], _PREC, round_nearest) for col in cols] for row in X]


def _raw_add(X: list, Y: list) -> list:
    from mpmath.libmp import mpf_add, round_nearest  # noqa: PLC0415

    return [[mpf_add(a, b, _PREC, round_nearest) for a, b in zip(r, s)] for r, s in zip(X, Y)]


def _raw_half(X: list, k: int) -> list:
    from mpmath.libmp import mpf_shift  # noqa: PLC0415

    return [[mpf_shift(a, -k) for a in r] for r in X]


def _raw_plus_one(X: list) -> list:
    from mpmath.libmp import fone, mpf_add, round_nearest  # noqa: PLC0415

    return [[mpf_add(a, fone, _PREC, round_nearest) if i == j else a for j, a in enumerate(r)] for i, r in enumerate(X)]


def _raw_doubles(Xs: list) -> np.ndarray:
    from mpmath.libmp import round_nearest, to_float  # noqa: PLC0415

    return np.array([[[to_float(a, rnd=round_nearest) for a in r] for r in X] for X in Xs])


_INTS = (_mul, _add, _half, _plus_one, _doubles)
_RAW = (_raw_mul, _raw_add, _raw_half, _raw_plus_one, _raw_doubles)


def ladder(A: np.ndarray, span: float, levels: int) -> np.ndarray:
    """(levels + 1, 4, n, n): e^{hA}, phi_1, phi_2, phi_3 (hA) for h = span 2^-l, in
    extended precision (mpmath's arithmetic at _DPS digits): the Taylor series at the
    finest level (||hA|| small, no cancellation), then the doubling identities up the
    ladder (all functions of one matrix commute): e^{2z} = (e^z)^2,
    phi_1(2z) = phi_1 (e^z + 1) / 2, phi_2(2z) = phi_2 / 2 + phi_1^2 / 4,
    phi_3(2z) = phi_3 / 4 + phi_2 (phi_1 + 1) / 8. Scaling and squaring of the augmented
    matrix in double overflows on the stiff observer blocks (|h lambda| up to 1e6); this
    does not."""
    n = A.shape[0]
    out = np.zeros((levels + 1, 4, n, n))
    As, sc = exact.balance(A)  # S^-1 A S, S = diag(sc): powers of two (the same on every machine)
    back = sc[:, None] / sc[None, :]  # X -> S X S^-1, entrywise (exact)
    h_f = span / 2.0**levels
    norm = max(math.fsum(abs(v) for v in col) for col in As.T.tolist()) * h_f
    extra = max(0, math.ceil(math.log2(norm / 0.05))) if norm > 0.05 else 0  # doublings below the finest level
    I = (np.array([[int(i == j) for j in range(n)] for i in range(n)], dtype=object), 0, 1)
    Am, Ae, _ = _exact(As)
    hm, he = math.frexp(h_f)
    Z = _rounded((Am * int(hm * 2.0**53)).ravel().tolist(), Ae + he - 53 - extra, (n, n))  # exact: 53 x 53 bits
    # phi_k = sum_j Z^j / (j + k)!, summed in this order (as sum() of mpmath matrices). A
    # term below a quarter of the last bit of every entry of the partial sum (and zero where
    # the sum is) leaves it as it is: it is skipped, and the series stops where bounds of
    # all later terms (|Z^{j+1}| <= |Z^j| |Z| entry by entry) are that small too.
    BZ = _log2_bound(Z)
    slack = (n - 1).bit_length() + 1  # log2 n, and the rounding
    P, BP = I, _log2_bound(I)
    phi, BS = [None] * 3, [None] * 3
    for j in range(_TAYLOR_TERMS):
        if j:
            P = Z if j == 1 else _mul(P, Z)  # I Z = Z exactly
            BP = _log2_bound(P)
        moved = False
        for k in range(3):
            f = math.factorial(j + k + 1)
            if j and _negligible(BP, f, BS[k]):
                continue
            t = _div(P, f)
            phi[k] = t if phi[k] is None else _add(phi[k], t)
            BS[k] = _log2_bound(phi[k])
            moved = True
        if not moved:
            B = BP
            for jj in range(j + 1, _TAYLOR_TERMS):
                B = (B[:, :, None] + BZ[None, :, :]).max(axis=1) + slack
                if not all(_negligible(B, math.factorial(jj + k + 1), BS[k]) for k in range(3)):
                    break
            else:
                break
    E = _plus_one(_mul(Z, phi[0]))
    ops, state = _INTS, [E, *phi]
    for lev in range(levels + extra, -1, -1):
        if ops is _INTS and max(X[2] for X in state) > _WIDE:
            ops, state = _RAW, [_raw(X) for X in state]
        mul, add, half, plus_one, doubles = ops
        if lev <= levels:
            out[lev] = doubles(state) * back
        if lev == 0:
            break
        E, p1, p2, p3 = state
        state = [mul(E, E), half(mul(p1, plus_one(E)), 1), add(half(p2, 1), half(mul(p1, p1), 2)),
                 add(half(p3, 2), half(mul(p2, plus_one(p1)), 3))]
    return out
