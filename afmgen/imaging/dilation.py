"""The surface as the spherical tip sees it: the grey-scale dilation of the topography by
the tip's sphere (radius r_t), computed once before a scan.

The apex of a sphere of radius R resting on the surface h stands at
    h_dil(x) = max_d [ h(x + d) + sqrt(R^2 - |d|^2) - R ],   |d| <= R,
the height at which the tip apex touches first. The image of an ideal instrument is
h_dil, not h: this is the tip convolution every AFM image carries.

The offsets d are the grid offsets within the sphere and within the footprint rectangle
(the reach of ``footprint_radius`` on each axis), and the edges are continued by their
nearest values (as ``scipy.ndimage.grey_dilation(..., mode="nearest")`` with that
footprint and structure; the result is the same bit for bit). Two things keep a tall
feature (a particle, a rough surface: a reach of hundreds of grid points) cheap in memory
and time, without changing a single value:

- offsets that land beyond the grid on an axis are left out: they read an edge value,
  which a shorter offset (a higher cap of the sphere) reads too;
- the maximum is taken over blocks of B x B points: a block of surface points is skipped
  for a block of targets when its highest point plus the highest cap between the two
  blocks cannot exceed a value the targets already reach for sure (the highest point of
  some block plus the lowest cap between them). Only the exact sums h + cap are
  compared, so the maximum is unchanged.
"""

from __future__ import annotations

import hashlib
import math
import sys
import time

import numpy as np

from afmgen.cache import memo

_CACHE = memo("afmgen.imaging.dilation.surfaces")  # dilated surfaces of this process, by content
BLOCK = 8  # grid points per block side
PAIRS_PER_BATCH = 256  # block pairs evaluated together (b^4 doubles each: 8 MB)
BOUND_ENTRIES = 1 << 21  # block pairs whose bounds are held at once (the pruning step's memory)


def footprint_radius(height: np.ndarray, r_t: float) -> float:
    """Lateral reach [m] of the dilation: beyond sqrt(R^2 - (R - span)^2), span the height
    range of the sample, the sphere lies below every point and cannot touch."""
    span = float(np.max(height) - np.min(height))
    if span <= 0:
        return 0.0
    return math.sqrt(max(r_t**2 - (r_t - min(span, r_t)) ** 2, 0.0))


def dilate(height: np.ndarray, dx: float, dy: float, r_t: float, progress: bool = False) -> np.ndarray:
    """h_dil on the same grid (ny, nx) [m] for a sphere of radius r_t [m]; the edges are
    continued by their nearest values. Kept per process by the content of the inputs
    (frames of one sample dilate it once). ``progress``: a progress bar on stderr."""
    height = np.ascontiguousarray(height, dtype=float)
    key = hashlib.sha256(height.tobytes() + repr((height.shape, dx, dy, r_t)).encode()).hexdigest()
    if key not in _CACHE:
        _CACHE[key] = _dilate(height, dx, dy, r_t, progress)
        _CACHE[key].setflags(write=False)
    return _CACHE[key]


def timed_dilate(height: np.ndarray, dx: float, dy: float, r_t: float, progress: bool = False) -> tuple[np.ndarray, float]:
    """``dilate`` and its wall time [s] (near 0 when this process dilated the same surface before)."""
    t0 = time.perf_counter()
    out = dilate(height, dx, dy, r_t, progress)
    return out, time.perf_counter() - t0


def caps(shape: tuple[int, int], dx: float, dy: float, r_t: float, reach: float) -> tuple[np.ndarray, int, int]:
    """The sphere's cap sqrt(R^2 - |d|^2) - R [m] at the grid offsets d (2 pj + 1, 2 pi + 1),
    -inf outside the sphere, and the half-widths (pj, pi): the reach on each axis in grid
    points, at most the grid's own extent (an offset past the grid reads an edge value
    that a shorter offset, with a higher cap, reads too)."""
    ny, nx = shape
    ri, rj = int(math.floor(reach / dx)), int(math.floor(reach / dy))
    pi, pj = min(ri, nx - 1), min(rj, ny - 1)
    di = np.arange(-pi, pi + 1) * dx
    dj = np.arange(-pj, pj + 1) * dy
    D2 = dj[:, None] ** 2 + di[None, :] ** 2
    inside = D2 <= r_t**2
    return np.where(inside, np.sqrt(np.maximum(r_t**2 - D2, 0.0)) - r_t, -np.inf), pj, pi


def _windows(a: np.ndarray, rows: int, cols: int, stride: int, reduce) -> np.ndarray:
    """``reduce`` (np.max or np.min) of ``a`` over the windows rows x cols that start every
    ``stride`` points on both axes."""
    view = np.lib.stride_tricks.sliding_window_view(a, (rows, cols))[::stride, ::stride]
    return reduce(view, axis=(2, 3))


def _dilate(height: np.ndarray, dx: float, dy: float, r_t: float, progress: bool = False) -> np.ndarray:
    reach = footprint_radius(height, r_t)
    ny, nx = height.shape
    cap, pj, pi = caps(height.shape, dx, dy, r_t, reach)
    if pj == 0 and pi == 0:
        return np.array(height, dtype=float)
    b = BLOCK
    nJ, nI = -(-ny // b), -(-nx // b)  # target blocks
    K, L = -(-2 * pj // b), -(-2 * pi // b)  # block offsets 0..K, 0..L between a target block and its sources
    nQ, nP = nJ + K, nI + L  # source blocks
    # sources: the grid continued by its edge values over the footprint, then -inf to whole blocks
    src = np.full((nQ * b, nP * b), -np.inf)
    src[: ny + 2 * pj, : nx + 2 * pi] = np.pad(height, ((pj, pj), (pi, pi)), mode="edge")
    # target row j, column i reads src[j + pj + dj, i + pi + di]; between target block (J, I)
    # and source block (J + k, I + l) the offsets are dj + pj = k b + e - a (a, e in 0..b-1)
    cext = np.full(((K + 2) * b, (L + 2) * b), -np.inf)  # cap at [dj + pj + b - 1, di + pi + b - 1]
    cext[b - 1 : b + 2 * pj, b - 1 : b + 2 * pi] = cap
    cap_hi = _windows(cext, 2 * b - 1, 2 * b - 1, b, np.max)[: K + 1, : L + 1]
    cap_lo = _windows(cext, 2 * b - 1, 2 * b - 1, b, np.min)[: K + 1, : L + 1]
    blocks = src.reshape(nQ, b, nP, b).transpose(0, 2, 1, 3).reshape(nQ, nP, b * b)
    top = blocks.max(axis=2)  # highest point of every source block
    low = np.full((nJ * b, nI * b), np.inf)
    low[:ny, :nx] = height
    floor_ = low.reshape(nJ, b, nI, b).min(axis=(1, 3))  # h_dil >= h >= the target block's lowest point
    a = np.arange(b)
    rows = (a[None, :] - a[:, None] + b - 1)  # [a, e] -> e - a + b - 1
    r_idx = np.repeat(np.repeat(rows, b, axis=0), b, axis=1)  # targets (a, c), sources (e, f), flattened
    c_idx = np.tile(rows, (b, b))
    flat, cflat = r_idx * cext.shape[1] + c_idx, cext.ravel()
    out = np.full((nJ, nI, b * b), -np.inf)
    per_row = max(1, BOUND_ENTRIES // max(1, nI * (K + 1) * (L + 1)))  # target block rows whose bounds fit at once
    bar = None
    if progress and nJ * nI * (K + 1) * (L + 1) > BOUND_ENTRIES:  # more than a second or so
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=ny, unit="line", desc="tip dilation", file=sys.stderr, leave=False)
    windows = np.lib.stride_tricks.sliding_window_view(top, (K + 1, L + 1))  # (nJ, nI, K + 1, L + 1)
    for J0 in range(0, nJ, per_row):
        J1 = min(nJ, J0 + per_row)
        win = windows[J0:J1]
        sure = np.maximum((win + cap_lo).max(axis=(2, 3)), floor_[J0:J1])  # every target of the block reaches it
        hi = win + cap_hi  # no point of the source block, at no offset between the blocks, gives more
        keep = (hi >= sure[:, :, None, None]) & np.isfinite(hi)
        Js, Is, ks, ls = np.nonzero(keep)  # in C order: the pairs of one target block are adjacent
        Js = Js + J0
        for t0 in range(0, len(Js), PAIRS_PER_BATCH):
            J, I, k, l = (v[t0 : t0 + PAIRS_PER_BATCH] for v in (Js, Is, ks, ls))
            cblk = np.take(cflat, (k * b * cext.shape[1] + l * b)[:, None, None] + flat)  # (pairs, targets b^2, sources b^2)
            vals = (blocks[J + k, I + l][:, None, :] + cblk).max(axis=2)
            first = np.flatnonzero(np.r_[True, (J[1:] != J[:-1]) | (I[1:] != I[:-1])])
            J, I = J[first], I[first]
            out[J, I] = np.maximum(out[J, I], np.maximum.reduceat(vals, first, axis=0))
        if bar is not None:
            bar.update(min(ny, J1 * b) - J0 * b)
    if bar is not None:
        bar.close()
    return out.reshape(nJ, nI, b, b).transpose(0, 2, 1, 3).reshape(nJ * b, nI * b)[:ny, :nx].copy()
