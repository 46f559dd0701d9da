"""Machine-independent arithmetic for the numbers that enter generated code.

A number of ``design.json``, a template or a kernel must be the same double on every
machine: whatever the BLAS (OpenBLAS, MKL, Accelerate), its kernel (SSE, AVX2, AVX-512,
NEON), numpy's SIMD dispatch of ``log10`` or ``power``, or the platform's libm ``pow``.
Matrix products, solves and inverses through BLAS/LAPACK, and numpy's vectorised
transcendental functions, differ in their last bits between those; so do libm's ``pow``
implementations. The design therefore forms every derived quantity here, in mpmath at
``DPS`` decimal digits (pure Python integer arithmetic: the same bits everywhere), and
rounds it to double once, at the end (``float(mpf)`` rounds correctly).

What is still computed in double elsewhere is a single IEEE-754 operation at a time
(``+ - * /`` and ``sqrt``, in Python, numpy element-wise, or CasADi's expression graph,
which evaluates one operation per instruction in a fixed order): IEEE-754 defines each
result exactly, so it is the same on every conforming machine. docs/design.md says which
numbers are formed where, and ``tests/test_machine.py`` regenerates the tree under other
BLAS kernels and numpy dispatch levels.

mpmath is imported on first use, so that a run that only loads cached results does not
pay for it.
"""

from __future__ import annotations

import numpy as np

DPS = 50  # decimal digits of every intermediate


def mpmath():
    """The mpmath module (imported on first use)."""
    import mpmath as mp  # noqa: PLC0415 - a run on a warm cache never needs it

    return mp


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)


def _scalar_power(x: float, y: float) -> float:
    if float(y).is_integer() and int(y) in (0, 1):
        return 1.0 if int(y) == 0 else float(x)
    mp = mpmath()
    with mp.workdps(DPS):
        return float(mp.power(mp.mpf(float(x)), mp.mpf(float(y))))


def power(x, y):
    """x ** y rounded once to double when x holds numbers (a float, a numpy array or a
    numeric CasADi DM, element by element) and y is a number: libm's ``pow`` and numpy's
    vectorised power differ in their last bit between platforms. The ordinary ``x ** y``
    for symbols (CasADi SX, sympy)."""
    if not _is_number(y):
        return x**y
    if _is_number(x):
        return _scalar_power(x, y)
    if isinstance(x, np.ndarray) and x.dtype.kind in "fi":
        return np.array([_scalar_power(v, y) for v in x.ravel().tolist()], dtype=float).reshape(x.shape)
    if type(x).__name__ == "DM":  # numeric CasADi matrix (casadi itself is not imported here)
        return type(x)(power(np.array(x, dtype=float), y))
    return x**y


def sixth_root_ratio(num: float, den: float, factor: float = 1.0) -> float:
    """(num / (factor den))^(1/6) of the exact quotient, rounded to double once (z_b of (2.4))."""
    mp = mpmath()
    with mp.workdps(DPS):
        return float(mp.root(mp.mpf(float(num)) / (mp.mpf(float(factor)) * mp.mpf(float(den))), 6))


def to_mp(a):
    """A numpy array (or nested list) of doubles as an mpmath matrix (exactly), a 1-D
    array as a column."""
    mp = mpmath()
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    return mp.matrix(arr.tolist())


def to_float(M) -> np.ndarray:
    """An mpmath matrix as a 2-D numpy array, every entry rounded to double once."""
    return np.array([[float(M[i, j]) for j in range(M.cols)] for i in range(M.rows)], dtype=float).reshape(M.rows, M.cols)


def solve(A, B):
    """X with A X = B (mpmath matrices, LU with partial pivoting at the working precision)."""
    mp = mpmath()
    cols = [mp.lu_solve(A, B[:, j]) for j in range(B.cols)]
    X = mp.matrix(A.cols, B.cols)
    for j, c in enumerate(cols):
        for i in range(A.cols):
            X[i, j] = c[i]
    return X


def inverse(A):
    """A^-1 (mpmath matrix)."""
    return mpmath().inverse(A)


def _decimal(v):
    """The exact decimal value of an mpf (binary, so its decimal expansion terminates)."""
    from decimal import Decimal, localcontext  # noqa: PLC0415

    sign, man, exp, _ = v._mpf_
    with localcontext() as ctx:
        ctx.prec = 100000  # more than any mpf of DPS digits needs: the product below is exact
        d = Decimal(man) * (Decimal(2) ** exp if exp >= 0 else Decimal(5) ** -exp / Decimal(10) ** -exp)
        return -d if sign else d


def round_decimal(v, digits: int) -> float:
    """The mpf (or double) ``v`` rounded to ``digits`` significant decimal digits, half to
    even, from its exact value, then to the nearest double."""
    from decimal import ROUND_HALF_EVEN, Decimal, localcontext  # noqa: PLC0415

    mp = mpmath()
    v = v if isinstance(v, mp.mpf) else mp.mpf(float(v))
    if v == 0:
        return 0.0
    d = _decimal(v)
    with localcontext() as ctx:
        ctx.prec = 100000
        q = d.quantize(Decimal(1).scaleb(d.adjusted() - digits + 1), rounding=ROUND_HALF_EVEN)
    return float(q)


def round_sig(M, digits: int) -> np.ndarray:
    """Every entry of ``M`` (an mpmath matrix, or doubles) rounded to ``digits`` significant
    decimal digits from its exact value (:func:`round_decimal`), then to the nearest double
    (zeros stay zero): the decimal rounding is done on the digits, never by scaling in
    double."""
    mp = mpmath()
    if isinstance(M, mp.matrix):
        return np.array([[round_decimal(M[i, j], digits) for j in range(M.cols)] for i in range(M.rows)], dtype=float)
    arr = np.asarray(M, dtype=float)
    return np.array([round_decimal(v, digits) for v in arr.ravel().tolist()], dtype=float).reshape(arr.shape)


def balance(A) -> tuple[np.ndarray, np.ndarray]:
    """(S^-1 A S, s) with S = diag(s), s powers of two, that evens out the norms of A's
    rows and columns: LAPACK's scaling-only balancing (xGEBAL, job 'S', the algorithm
    scipy's ``matrix_balance(permute=False)`` calls), computed in Python so that it does
    not depend on the BLAS norm kernel. Norms are the correctly rounded sums of the
    squares (``math.fsum``) and the scalings are exact, so the result is the same on every
    machine."""
    import math  # noqa: PLC0415

    a = np.array(A, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError("balance: the matrix has a non-finite entry")
    n = a.shape[0]
    scale = np.ones(n)
    radix, factor = 2.0, 0.95
    sfmin1 = np.finfo(float).tiny / np.finfo(float).eps  # LAPACK's DLAMCH('S') / DLAMCH('P') = 2^-970
    sfmax1 = 1.0 / sfmin1
    sfmin2, sfmax2 = sfmin1 * radix, 1.0 / (sfmin1 * radix)

    def norm2(values: list[float]) -> float:
        # scaled by a power of two first, so that no square overflows or underflows
        top = max(abs(v) for v in values)
        if top == 0.0:
            return 0.0
        k = math.frexp(top)[1]
        scaled = [math.ldexp(v, -k) for v in values]
        return math.ldexp(math.sqrt(math.fsum(t * t for t in scaled)), k)

    noconv = True
    while noconv:
        noconv = False
        for i in range(n):
            col, row = a[:, i].tolist(), a[i, :].tolist()
            c, r = norm2(col), norm2(row)
            ca, ra = max(abs(v) for v in col), max(abs(v) for v in row)
            if c == 0.0 or r == 0.0:
                continue
            g, f, s = r / radix, 1.0, c + r
            while c < g and max(f, c, ca) < sfmax2 and min(r, g, ra) > sfmin2:
                f, c, ca, r, g, ra = f * radix, c * radix, ca * radix, r / radix, g / radix, ra / radix
            g = c / radix
            while g >= r and max(r, ra) < sfmax2 and min(f, c, g, ca) > sfmin2:
                f, c, g, ca, r, ra = f / radix, c / radix, g / radix, ca / radix, r * radix, ra * radix
            if c + r >= factor * s:
                continue
            if f < 1.0 and scale[i] < 1.0 and f * scale[i] <= sfmin1:
                continue
            if f > 1.0 and scale[i] > 1.0 and scale[i] >= sfmax1 / f:
                continue
            scale[i] *= f
            noconv = True
            a[i, :] *= 1.0 / f
            a[:, i] *= f
    return a, scale
