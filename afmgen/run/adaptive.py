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
from typing import TYPE_CHECKING

import numpy as np

from afmgen import abi
from afmgen.design import matfun
from afmgen.design.matfun import ladder
from afmgen.design.stability import axis_blocks
from afmgen import cache
from afmgen.cache import installed_version, memo
from afmgen.files import source_fingerprint
from afmgen.modelfile import facts
from afmgen.modelfile.facts import observer_unit
from afmgen.physics.observers import STATE_NAMES

if TYPE_CHECKING:
    from afmgen.design.description import Description

LENGTH_SCALE = 1e-9  # m: the tip's scale in the thesis runs; the default atol is rtol times it
RTOL_MIN = facts.RTOL_MIN
H_FINEST = 1e-16  # s: the exponential method's smallest step is the first H 2^-l below it
# The exponential method's largest step spans 2^ETD_UP output intervals (its rows inside
# from the step's dense output); imaging frames keep the row spacing as the largest step.
ETD_UP = 6


def state_units(desc: Description) -> list[str]:
    """SI unit of every component of the loop's state w (plant, observer, amplifier, force loop)."""
    units = list(facts.PLANT_UNITS)
    for name in STATE_NAMES[desc.loop.observer] if desc.loop.observer else ():
        units += [observer_unit(name)] * 3
    units += ["V"] * desc.loop.n_a + ["m"] * desc.loop.n_s
    return units


def atol_vector(desc: Description, atol: float, observer: bool = True) -> np.ndarray:
    """Absolute tolerance of each state from ``atol`` [m], the one for positions: a
    position error atol on axis i is, at the tip's natural angular frequency
    omega_i = sqrt(K_t,i / M_t,i), a velocity error atol omega_i and an acceleration error
    atol omega_i^2; an amplifier voltage gets the error that moves the piezotube by atol
    (:func:`amplifier_volts`). ``observer=False`` leaves the observer's estimates out of
    the error control (atol = inf): the exponential method integrates their dynamics,
    which are linear, exactly, and their integration error reaches the plant only through
    u, where the plant's states measure it (docs/integrators.md)."""
    out = []
    n_obs = desc.loop.n_o
    k_amp = facts.amplifier_states(desc.loop).start  # the amplifier's outputs, one per axis
    for k, unit in enumerate(state_units(desc)):
        if not observer and facts.N_X <= k < facts.N_X + n_obs:
            out.append(np.inf)
            continue
        if unit == "V":
            out.append(atol * amplifier_volts(desc, k - k_amp))
            continue
        ax = desc.axes[k % 3] if k < desc.loop.n_w - desc.loop.n_s else desc.axes[2]
        omega = math.sqrt(float(ax.k_t) / float(ax.m_t))
        out.append(atol * {"m": 1.0, "m/s": omega, "m/s^2": omega**2}[unit])
    return np.array(out)


def amplifier_volts(desc: Description, i: int) -> float:
    """V per m: the error of the amplifier's output u_a on axis i that moves the
    piezotube by 1 m. An error d of u_a reaches the plant as the piezotube's acceleration
    b d (b = T_i / M_p,i, read off J) for as long as the amplifier takes to forget it,
    1 / omega_a (omega_a = 2 pi bandwidth, its pole in J): a velocity kick b d / omega_a,
    which moves the piezotube by b d / (omega_a omega_p) (omega_p = sqrt(K_p,i / M_p,i)).
    An amplifier slower than the piezotube holds the error for longer than the piezotube
    takes to follow it: the static deflection b d / omega_p^2 = T_i d / K_p,i. Together:
    omega_p max(omega_a, omega_p) / b = (K_p,i / T_i) max(1, omega_a / omega_p). (The static rule alone, K_p,i / T_i, is
    omega_a / omega_p times tighter for a fast amplifier, 15.7 for 100 kHz on the thesis'
    piezotube: the command's saturation in the first 1e-17 s of an observer run, while
    the estimates peak, then asks for a shorter step than the exponential method has.)"""
    J = desc.loop.J
    k_amp = facts.amplifier_states(desc.loop).start
    b = float(J[facts.N_X - 3 + i, k_amp + i])  # m/s^2 per V: d v_p / d u_a
    omega_a = -float(J[k_amp + i, k_amp + i])  # 1/s
    ax = desc.axes[i]
    omega_p = math.sqrt(b * float(ax.k_p) / float(ax.T))  # K_p / M_p = b K_p / T
    return float(ax.k_p) / float(ax.T) * max(1.0, omega_a / omega_p)  # omega_p^2 / b = K_p / T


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
    amp, period, step = (float(v) for v in abi.reference(p))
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
    # t is sorted (k ascends, and rounding keeps the order): unique by dropping repeats,
    # as np.unique would, without its import of numpy.ma (14 ms in a fresh process)
    t = t[(t > t0) & (t < t1)]
    return t[np.concatenate([[True], t[1:] != t[:-1]])] if len(t) else t


def n_levels(span: float) -> int:
    """Levels of the exponential method's ladder for an output span [s]: steps span 2^-l,
    l = 0 .. n - 1, down to the first one below H_FINEST."""
    return int(min(58, max(2, math.ceil(math.log2(span / H_FINEST)) + 1)))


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
    """:func:`afmgen.design.matfun.ladder` of one axis block, kept in the derived-results cache
    (``<cache>/derived/<key>.npy``: a block, not the whole loop, so a sweep of many plants
    stores kilobytes per plant) and for the process."""
    A = np.ascontiguousarray(A, dtype=float)
    key = hashlib.sha256(b"etd3-ladder-v1\0" + _table_code() + repr(A.shape).encode() + A.tobytes()
                         + np.array([span, levels], dtype=float).tobytes()).hexdigest()
    if key in _MEMO:
        return _MEMO[key]
    lad = cache.stored(cache.root() / "derived" / f"{key}.npy", lambda p: _load(p, (levels + 1, 4, *A.shape)),
                       lambda: ladder(A, span, levels), _save)
    _MEMO[key] = lad
    return lad


def _load(path, shape: tuple) -> np.ndarray:
    """The array stored at ``path``; ValueError if it has not ``shape`` (a stale file)."""
    a = np.load(path)
    if a.shape != shape or a.dtype != np.float64:
        raise ValueError("stale")
    return a


def _save(a: np.ndarray, fh) -> None:
    np.save(fh, a)


_CODE = memo("afmgen.run.adaptive.code")  # "code" -> _table_code(), read once per process


def _table_code() -> bytes:
    """What computes the tables, for their cache keys: this module's and the matrix
    functions' sources and the versions of mpmath (its arithmetic) and numpy."""
    if "code" not in _CODE:
        versions = " ".join(f"{n}={installed_version(n)}" for n in ("mpmath", "scipy", "numpy"))
        _CODE["code"] = (source_fingerprint(__file__, matfun.__file__) + "\0" + versions + "\0").encode()
    return _CODE["code"]


def etd_pair(desc, span: float, levels: int) -> np.ndarray:
    """(2, levels + 1, 5, n, n): the tables of J, then of L (the loop's Jacobian with the
    input held), the two linear parts the exponential method switches between per axis
    (the command inside its bounds, or clipped); kept for the process like etd_tables,
    and on disk (``<cache>/derived/<key>.npy``, keyed by J, L, span, levels and the
    tables' code), so that a later process reads the pair instead of assembling it.
    ``desc``: a Description or a run-time record (afmgen.run.record)."""
    J, L = (np.ascontiguousarray(m, dtype=float) for m in (desc.loop.J, desc.loop.L))
    return _kept(b"etd3-pair", (J, L, span, levels), lambda: _stored_pair(J, L, span, levels))


def _stored_pair(J: np.ndarray, L: np.ndarray, span: float, levels: int) -> np.ndarray:
    h = hashlib.sha256(b"etd3-pair-v1\0" + _table_code() + repr(J.shape).encode())
    for x in (J, L, np.array([span, levels], dtype=float)):
        h.update(x.tobytes())
    shape = (2, levels + 1, 5, *J.shape)
    return cache.stored(cache.root() / "derived" / f"{h.hexdigest()}.npy", lambda p: _load(p, shape),
                        lambda: np.stack([etd_tables(J, span, levels), etd_tables(L, span, levels)]), _save)


def etd_tables(J: np.ndarray, span: float, levels: int) -> np.ndarray:
    """(levels + 1, 5, n, n): for h = span 2^-l the matrices e^{hJ}, h phi_1(hJ) and the
    ETD3RK weights h (phi_1 - 3 phi_2 + 4 phi_3), h (4 phi_2 - 8 phi_3), h (4 phi_3 - phi_2),
    of phi_k(z) = (e^z - sum_{j<k} z^j / j!) / z^k, per axis block of J (a block-diagonal J
    gives block-diagonal tables), computed in 34 digits (:func:`_ladder_block`), each block's
    ladder cached (:func:`_cached_ladder`)."""
    J = np.ascontiguousarray(J, dtype=float)
    return _kept(b"etd3-tables", (J, span, levels), lambda: _tables(J, float(span), int(levels)))


_TABLES = memo("afmgen.run.adaptive.tables")  # key -> read-only tables, the last _TABLES_KEPT
_TABLES_KEPT = 16  # loops' tables kept (a few MB each at most)


def _kept(kind: bytes, parts: tuple, make) -> np.ndarray:
    """make(), read-only, kept for the process under (kind, parts: arrays and numbers):
    assembling the tables costs as much as a short run. The oldest entry goes first."""
    h = hashlib.sha256(kind + b"\0")
    for x in parts:
        h.update(np.ascontiguousarray(x, dtype=float).tobytes())
    key = h.hexdigest()
    if key not in _TABLES:
        tab = make()
        tab.setflags(write=False)
        if len(_TABLES) >= _TABLES_KEPT:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[key] = tab
    return _TABLES[key]


_MEMO = memo("afmgen.run.adaptive.ladders")  # key -> one axis block's ladder
