"""Error-controlled integration of the generated loop: what the C function
``<p>_simulate_adaptive`` needs from Python, computed once per run.

* :func:`atol_vector`: the absolute tolerance per state, from one length (m).
* :func:`output_times`: the rows' times, the fixed-step grid's (every ``record_every`` dt).
* :func:`reference_breaks`: the corners and steps of the reference, where DOPRI54 ends a step.
* :func:`etd_tables`: the matrix functions e^{hJ}, phi_k(hJ) of the exponential method
  on its dyadic ladder of steps.

docs/integrators.md says why each choice is made.
"""

from __future__ import annotations

import hashlib
import math

import mpmath as mp
import numpy as np
import scipy.linalg as sla

from afmgen.design.description import Description
from afmgen.design.stability import axis_blocks
from afmgen.files import write_atomic
from afmgen.run.derived import cache_root
from afmgen.spec import facts

LENGTH_SCALE = 1e-9  # m: the tip's scale in the thesis runs; the default atol is rtol times it
RTOL_MIN = facts.RTOL_MIN
H_FINEST = 1e-16  # s: the exponential method's smallest step is the first H 2^-l below it
# The exponential method's largest step spans 2^ETD_UP output intervals (its rows inside
# from the step's dense output); imaging frames keep the pixel time as the largest step.
ETD_UP = 6


def state_units(desc: Description) -> list[str]:
    """SI unit of every component of the loop's state w (plant, observer, amplifier, force loop)."""
    units = list(facts.PLANT_UNITS)
    for name in desc.json()["observer_states"]:
        units += [facts.observer_unit(name)] * 3
    units += ["V"] * desc.loop.n_a + ["m"] * desc.loop.n_s
    return units


def atol_vector(desc: Description, atol: float, observer: bool = True) -> np.ndarray:
    """Absolute tolerance of each state from ``atol`` [m], the one for positions: a
    position error atol on axis i is, at the tip's natural angular frequency
    omega_i = sqrt(K_t,i / M_t,i), a velocity error atol omega_i and an acceleration error
    atol omega_i^2; an amplifier voltage gets the voltage that deflects the piezotube by
    atol at rest (K_p,i atol / T_i). ``observer=False`` leaves the observer's estimates
    out of the error control (atol = inf): the exponential method integrates their
    dynamics, which are linear, exactly, and their integration error reaches the plant
    only through u, where the plant's states measure it (docs/integrators.md)."""
    out = []
    n_obs = desc.loop.n_o
    for k, unit in enumerate(state_units(desc)):
        if not observer and facts.N_X <= k < facts.N_X + n_obs:
            out.append(np.inf)
            continue
        ax = desc.axes[k % 3] if k < desc.loop.n_w - desc.loop.n_s else desc.axes[2]
        omega = math.sqrt(float(ax.k_t) / float(ax.m_t))
        scale = {"m": 1.0, "m/s": omega, "m/s^2": omega**2, "V": float(ax.k_p) / float(ax.T)}[unit]
        out.append(atol * scale)
    return np.array(out)


def output_times(n_steps: int, dt: float, record_every: int) -> np.ndarray:
    """The rows of a run of n_steps steps of dt [s], one every record_every steps and the
    last step: t = (n record_every) dt, then n_steps dt when it is not on that grid (the
    fixed-step loop's rows, so both kinds of run give the same .npz layout)."""
    n = np.arange(0, n_steps + 1, record_every, dtype=np.int64)
    if n[-1] != n_steps:
        n = np.append(n, n_steps)
    return n.astype(float) * dt


def reference_breaks(p: np.ndarray, t0: float, t1: float, settle: float | None = None) -> np.ndarray:
    """Times in (t0, t1) [s] where the reference of the run-time parameters p has a corner
    (a reversal of the x triangle) or a step (y, once per line), sorted and unique. The
    raster (afmgen.physics.model.raster_reference) has them at multiples of a quarter line
    period; a scan frame (scan_reference, ``settle`` given) at its start and at every half
    line after it. The zero reference has none."""
    amp, period, step = float(p[0]), float(p[1]), float(p[2])
    if amp == 0.0 and step == 0.0:
        return np.zeros(0)
    if settle is None:
        q = period / 4.0
        k = np.arange(math.floor(t0 / q), math.ceil(t1 / q) + 1)
        t = k * q
    else:
        q = period / 2.0
        k = np.arange(max(0, math.floor((t0 - settle) / q)), math.ceil((t1 - settle) / q) + 1)
        t = settle + k * q
    return np.unique(t[(t > t0) & (t < t1)])


def n_levels(span: float) -> int:
    """Levels of the exponential method's ladder for an output span [s]: steps span 2^-l,
    l = 0 .. n - 1, down to the first one below H_FINEST."""
    return int(min(58, max(2, math.ceil(math.log2(span / H_FINEST)) + 1)))


_DPS = 34  # decimal digits of the tables' computation (mpmath), rounded to double at the end
_TAYLOR_TERMS = 24  # of phi_k(Z) at the finest level, where ||Z|| <= 0.05 (balanced)


def _ladder_block(A: np.ndarray, span: float, levels: int) -> np.ndarray:
    """(levels + 1, 4, n, n): e^{hA}, phi_1, phi_2, phi_3 (hA) for h = span 2^-l, in
    extended precision: the Taylor series at the finest level (||hA|| small, no
    cancellation), then the doubling identities up the ladder (all functions of one
    matrix commute): e^{2z} = (e^z)^2, phi_1(2z) = phi_1 (e^z + 1) / 2,
    phi_2(2z) = phi_2 / 2 + phi_1^2 / 4, phi_3(2z) = phi_3 / 4 + phi_2 (phi_1 + 1) / 8.
    Scaling and squaring of the augmented matrix in double overflows on the stiff
    observer blocks (|h lambda| up to 1e6); this does not."""
    n = A.shape[0]
    out = np.zeros((levels + 1, 4, n, n))
    As, (sc, _) = sla.matrix_balance(A, permute=False, separate=True)  # S^-1 A S, S = diag(sc): powers of two
    back = sc[:, None] / sc[None, :]  # X -> S X S^-1, entrywise (exact)
    h_f = span / 2.0**levels
    norm = float(np.abs(As).sum(axis=0).max()) * h_f
    extra = max(0, math.ceil(math.log2(norm / 0.05))) if norm > 0.05 else 0  # doublings below the finest level
    with mp.workdps(_DPS):
        I = mp.eye(n)
        Z = mp.matrix(As.tolist()) * (mp.mpf(h_f) / mp.mpf(2) ** extra)
        powers = [I]
        for _ in range(_TAYLOR_TERMS + 3):
            powers.append(powers[-1] * Z)
        phi = [sum((powers[j] / mp.factorial(j + k) for j in range(_TAYLOR_TERMS)), mp.zeros(n, n)) for k in (1, 2, 3)]
        E = I + Z * phi[0]
        for lev in range(levels + extra, -1, -1):
            if lev <= levels:
                for m, X in enumerate((E, *phi)):
                    out[lev, m] = np.array(X.tolist(), dtype=float) * back
            p1, p2, p3 = phi
            phi = [p1 * (E + I) / 2, p2 / 2 + p1 * p1 / 4, p3 / 4 + p2 * (p1 + I) / 8]
            E = E * E
    return out


def _tables(J: np.ndarray, span: float, levels: int) -> np.ndarray:
    n = J.shape[0]
    out = np.zeros((levels + 1, 5, n, n))
    for idx in axis_blocks(J):
        ix = np.ix_(idx, idx)
        lad = _cached_ladder(J[ix], span, levels)
        for lev in range(levels + 1):
            h = span * 2.0**-lev
            E, p1, p2, p3 = lad[lev]
            for m, X in enumerate((E, h * p1, h * (p1 - 3 * p2 + 4 * p3), h * (4 * p2 - 8 * p3), h * (4 * p3 - p2))):
                out[lev, m][ix] = X
    return out


def _cached_ladder(A: np.ndarray, span: float, levels: int) -> np.ndarray:
    """:func:`_ladder_block` of one axis block, kept in the derived-results cache
    (``<cache>/derived/<key>.npy``: a block, not the whole loop, so a sweep of many plants
    stores kilobytes per plant) and for the process."""
    A = np.ascontiguousarray(A, dtype=float)
    key = hashlib.sha256(b"etd3-ladder-v1\0" + A.tobytes() + np.array([span, levels], dtype=float).tobytes()).hexdigest()
    if key in _MEMO:
        return _MEMO[key]
    path = cache_root() / "derived" / f"{key}.npy"
    try:
        lad = np.load(path)
        if lad.shape != (levels + 1, 4, *A.shape):
            raise ValueError("stale")
    except (OSError, ValueError):
        lad = _ladder_block(A, span, levels)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(path, lambda fh: np.save(fh, lad))
        except OSError:
            pass  # a read-only cache only costs the recomputation
    _MEMO[key] = lad
    return lad


def etd_pair(desc: Description, span: float, levels: int) -> np.ndarray:
    """(2, levels + 1, 5, n, n): the tables of J, then of L (the loop's Jacobian with the
    input held), the two linear parts the exponential method switches between per axis
    (the command inside its bounds, or clipped); kept for the process like etd_tables."""
    J, L = (np.ascontiguousarray(m, dtype=float) for m in (desc.loop.J, desc.loop.L))
    key = hashlib.sha256(b"etd3-pair\0" + J.tobytes() + L.tobytes() + np.array([span, levels], dtype=float).tobytes()).hexdigest()
    if key not in _TABLES:
        pair = np.stack([etd_tables(J, span, levels), etd_tables(L, span, levels)])
        pair.setflags(write=False)
        if len(_TABLES) >= _TABLES_KEPT:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[key] = pair
    return _TABLES[key]


def etd_tables(J: np.ndarray, span: float, levels: int) -> np.ndarray:
    """(levels + 1, 5, n, n): for h = span 2^-l the matrices e^{hJ}, h phi_1(hJ) and the
    ETD3RK weights h (phi_1 - 3 phi_2 + 4 phi_3), h (4 phi_2 - 8 phi_3), h (4 phi_3 - phi_2),
    of phi_k(z) = (e^z - sum_{j<k} z^j / j!) / z^k, per axis block of J (a block-diagonal J
    gives block-diagonal tables), computed in 34 digits (:func:`_ladder_block`), each block's
    ladder cached (:func:`_cached_ladder`)."""
    J = np.ascontiguousarray(J, dtype=float)
    key = hashlib.sha256(b"etd3-tables\0" + J.tobytes() + np.array([span, levels], dtype=float).tobytes()).hexdigest()
    if key not in _TABLES:  # assembling them costs as much as a short run: kept for the process
        if len(_TABLES) >= _TABLES_KEPT:
            _TABLES.pop(next(iter(_TABLES)))
        tab = _tables(J, float(span), int(levels))
        tab.setflags(write=False)
        _TABLES[key] = tab
    return _TABLES[key]


_TABLES: dict[str, np.ndarray] = {}
_TABLES_KEPT = 16  # loops' tables kept (a few MB each at most)


_MEMO: dict[str, np.ndarray] = {}
