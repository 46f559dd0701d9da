"""The surface as the spherical tip sees it: the grey-scale dilation of the topography by
the tip's sphere (radius r_t), computed once before a scan with scipy.ndimage.

The apex of a sphere of radius R resting on the surface h stands at
    h_dil(x) = max_d [ h(x + d) + sqrt(R^2 - |d|^2) - R ],   |d| <= R,
the height at which the tip apex touches first. The image of an ideal instrument is
h_dil, not h: this is the tip convolution every AFM image carries.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
from scipy import ndimage

from afmgen.cache import memo

_CACHE = memo("afmgen.imaging.dilation.surfaces")  # dilated surfaces of this process, by content


def footprint_radius(height: np.ndarray, r_t: float) -> float:
    """Lateral reach [m] of the dilation: beyond sqrt(R^2 - (R - span)^2), span the height
    range of the sample, the sphere lies below every point and cannot touch."""
    span = float(np.max(height) - np.min(height))
    if span <= 0:
        return 0.0
    return math.sqrt(max(r_t**2 - (r_t - min(span, r_t)) ** 2, 0.0))


def dilate(height: np.ndarray, dx: float, dy: float, r_t: float) -> np.ndarray:
    """h_dil on the same grid (ny, nx) [m] for a sphere of radius r_t [m]; the edges are
    continued by their nearest values. Kept per process by the content of the inputs
    (frames of one sample dilate it once)."""
    height = np.ascontiguousarray(height, dtype=float)
    key = hashlib.sha256(height.tobytes() + repr((height.shape, dx, dy, r_t)).encode()).hexdigest()
    if key not in _CACHE:
        _CACHE[key] = _dilate(height, dx, dy, r_t)
        _CACHE[key].setflags(write=False)
    return _CACHE[key]


def _dilate(height: np.ndarray, dx: float, dy: float, r_t: float) -> np.ndarray:
    reach = footprint_radius(height, r_t)
    ri, rj = int(math.floor(reach / dx)), int(math.floor(reach / dy))
    if ri == 0 and rj == 0:
        return np.array(height, dtype=float)
    di = np.arange(-ri, ri + 1) * dx
    dj = np.arange(-rj, rj + 1) * dy
    D2 = dj[:, None] ** 2 + di[None, :] ** 2
    inside = D2 <= r_t**2
    cap = np.where(inside, np.sqrt(np.maximum(r_t**2 - D2, 0.0)) - r_t, -np.inf)
    # grey_dilation(f, structure=s)(x) = max_d f(x + d) + s(d) over the footprint (s is symmetric)
    return ndimage.grey_dilation(height, footprint=inside, structure=np.where(inside, cap, 0.0), mode="nearest")
