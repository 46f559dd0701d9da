"""Samples for imaging: a topography h(x, y) [m] on a grid and a material map (scale
factors of the Hamaker constants A_H and R_H), built in, from a TOML sample file, or
loaded from a Gwyddion file (.gwy, .gsf) or a NumPy array (.npy).

Grid convention (docs/imaging.md): ``height[j, i]`` is the height at x = x0 + i dx,
y = y0 + j dy; row j = 0 is the first scan line (smallest y), column i = 0 the left edge
(smallest x). Samples are centred on (0, 0) laterally.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from afmgen.errors import InputError


@dataclass(frozen=True, eq=False)
class Sample:
    """A sample: ``height`` (ny, nx) [m], ``a_A`` and ``a_R`` (ny, nx) [1] (scales of
    A_H and R_H), the grid origin ``x0``, ``y0`` and spacing ``dx``, ``dy`` [m]."""

    name: str
    height: np.ndarray
    a_A: np.ndarray
    a_R: np.ndarray
    x0: float
    y0: float
    dx: float
    dy: float
    params: dict = field(default_factory=dict)

    @property
    def size(self) -> tuple[float, float]:
        """Extent (x, y) [m] from the first to the last grid point."""
        ny, nx = self.height.shape
        return (nx - 1) * self.dx, (ny - 1) * self.dy


# Built-in kinds, their keys with defaults (SI) and units; a sample file or a
# `--sample kind:key=value,...` sets them.
KINDS: dict[str, dict[str, tuple[Any, str]]] = {
    "flat": {},
    "step": {"height": (3.35e-10, "m")},  # a monatomic graphite step, rising in +x at the centre
    "lattice": {"period": (5e-9, "m"), "amplitude": (5e-11, "m")},  # square lattice corrugation
    "defects": {"height": (2e-10, "m"), "radius": (1e-9, "m"), "count": (12, ""), "seed": (1, "")},
    "particle": {"radius": (2e-9, "m")},  # a sphere on the flat surface, centred (4 nm tall: scannable on the default frame)
    "rough": {"rms": (2e-10, "m"), "correlation": (2e-9, "m"), "seed": (1, "")},
    "domains": {"a_A": (1.5, "1"), "a_R": (1.0, "1")},  # right half: A_H and R_H scaled
}
COMMON = {"size": ((4e-8, 4e-8), "m"), "points": ((201, 201), "")}  # 0.2 nm spacing


def _pair(name: str, value, integer: bool = False) -> tuple:
    vals = value if isinstance(value, (list, tuple)) else (value, value)
    if len(vals) != 2:
        raise InputError(f"sample.{name}: must be one number or [x, y], got {value!r}")
    out = []
    for v in vals:
        ok = isinstance(v, int) if integer else isinstance(v, (int, float))
        if isinstance(v, bool) or not ok or not math.isfinite(v) or v <= 0:
            what = "an integer >= 2" if integer else "a finite number > 0"
            raise InputError(f"sample.{name}: must be {what} (or [x, y] of them), got {value!r}")
        if integer and v < 2:
            raise InputError(f"sample.{name}: must be an integer >= 2 (or [x, y] of them), got {value!r}")
        out.append(v)
    return tuple(out)


def _number(kind: str, key: str, value, unit: str):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"sample.{key}: must be a finite number{f' [{unit}]' if unit else ''} ({kind}), got {value!r}")
    if key in ("count", "seed"):
        if not isinstance(value, int) or value < 0:
            raise InputError(f"sample.{key}: must be an integer >= 0 ({kind}), got {value!r}")
    elif key not in ("height", "amplitude") and value <= 0:
        raise InputError(f"sample.{key}: must be > 0{f' [{unit}]' if unit else ''} ({kind}), got {value!r}")
    return value


def build(kind: str, values: dict[str, Any] | None = None) -> Sample:
    """A built-in sample of ``kind`` (KINDS) with ``values`` over its defaults."""
    if kind not in KINDS:
        raise InputError(f"sample.kind: must be one of {', '.join(KINDS)}, got {kind!r}")
    values = dict(values or {})
    allowed = {**COMMON, **KINDS[kind]}
    for k in values:
        if k not in allowed:
            raise InputError(f"sample.{k}: unknown key for kind {kind!r} (allowed: {', '.join(allowed)})")
    size = _pair("size", values.get("size", COMMON["size"][0]))
    nx, ny = _pair("points", values.get("points", COMMON["points"][0]), integer=True)
    par = {k: _number(kind, k, values.get(k, d), u) for k, (d, u) in KINDS[kind].items()}
    dx, dy = size[0] / (nx - 1), size[1] / (ny - 1)
    x = -size[0] / 2 + dx * np.arange(nx)
    y = -size[1] / 2 + dy * np.arange(ny)
    X, Y = np.meshgrid(x, y)  # [j, i]: row j at y[j]
    h, aA, aR = np.zeros((ny, nx)), np.ones((ny, nx)), np.ones((ny, nx))
    if kind == "step":
        h = np.where(X >= 0, par["height"], 0.0)
    elif kind == "lattice":
        k = 2 * np.pi / par["period"]
        h = par["amplitude"] / 2 * (np.cos(k * X) + np.cos(k * Y))
    elif kind == "defects":
        rng = np.random.default_rng(par["seed"])
        for n in range(par["count"]):
            cx, cy = rng.uniform(-size[0] / 2, size[0] / 2), rng.uniform(-size[1] / 2, size[1] / 2)
            bump = np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * par["radius"] ** 2))
            h = h + (par["height"] if n % 2 == 0 else -par["height"]) * bump  # adatoms and vacancies alternate
    elif kind == "particle":
        r2 = X**2 + Y**2
        R = par["radius"]
        h = np.where(r2 < R**2, R + np.sqrt(np.maximum(R**2 - r2, 0.0)), 0.0)  # resting on the surface: top at 2R
    elif kind == "rough":
        rng = np.random.default_rng(par["seed"])
        noise = rng.standard_normal((ny, nx))
        kx = np.fft.fftfreq(nx, dx) * 2 * np.pi
        ky = np.fft.fftfreq(ny, dy) * 2 * np.pi
        K2 = kx[None, :] ** 2 + ky[:, None] ** 2
        field_ = np.real(np.fft.ifft2(np.fft.fft2(noise) * np.exp(-K2 * par["correlation"] ** 2 / 4)))  # Gaussian ACF
        h = field_ * (par["rms"] / np.std(field_))
    elif kind == "domains":
        aA = np.where(X >= 0, par["a_A"], 1.0)
        aR = np.where(X >= 0, par["a_R"], 1.0)
    return Sample(kind, h, aA, aR, float(x[0]), float(y[0]), dx, dy, {"kind": kind, **par, "size": size,
                                                                       "points": (nx, ny)})


def parse_spec(spec: str, size: tuple[float, float] | None = None) -> Sample:
    """A sample from the command line: ``KIND[:key=value,...]`` (a built-in), or a path
    to a sample file (.toml), a Gwyddion file (.gwy, .gsf), or a .npy height map [m] (which
    needs ``size``, (x, y) [m])."""
    path = Path(spec)
    if path.suffix.lower() in (".toml", ".gwy", ".gsf", ".npy"):
        return load(path, size)
    kind, _, rest = spec.partition(":")
    values: dict[str, Any] = {}
    # key=value items, commas between them; size and points also take X,Y or [X,Y]
    items = [i.strip() for i in rest.replace("[", "").replace("]", "").split(",") if i.strip()]
    key = None
    for item in items:
        name, eq, text = item.partition("=")
        if eq:
            key = name.strip()
            if key in values:
                raise InputError(f"--sample: {key} given twice in {spec!r}")
            values[key] = []
        elif key in ("size", "points") and len(values[key]) == 1:
            text = item  # the Y of size=X,Y or points=NX,NY
        else:
            raise InputError(f"--sample: expected KIND:key=value,... (size=X,Y and points=NX,NY take two), got {spec!r}")
        try:
            values[key].append(int(text) if key in ("count", "seed", "points") else float(text))
        except ValueError:
            what = "an integer" if key in ("count", "seed", "points") else "a number"
            raise InputError(f"--sample: {key} must be {what}, got {text!r}") from None
    values = {k: (v[0] if len(v) == 1 else tuple(v)) for k, v in values.items()}
    return build(kind, values)


def load(path: Path, size: tuple[float, float] | None = None) -> Sample:
    """A sample from a file: .toml (a sample file, docs/imaging.md), .gwy or .gsf (the
    first data field, with its physical size), .npy (a height map [m]; ``size`` gives its
    extent (x, y) [m])."""
    if not path.is_file():
        raise InputError(f"--sample: {path.name}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".toml":
        try:
            raw = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"--sample: {path.name}: not a valid TOML sample file ({exc})") from None
        sec = raw.get("sample")
        if not isinstance(sec, dict) or "kind" not in sec:
            raise InputError(f"--sample: {path.name}: sample.kind: missing key (a [sample] table with kind = ...)")
        extra = [k for k in raw if k != "sample"]
        if extra:
            raise InputError(f"--sample: {path.name}: {extra[0]}: unknown section (allowed: sample)")
        values = {k: v for k, v in sec.items() if k != "kind"}
        try:
            s = build(sec["kind"], values)
        except InputError as exc:
            raise InputError(f"--sample: {path.name}: {exc}") from None
        return replace(s, params={**s.params, "file": path.name})
    if suffix == ".npy":
        if size is None:
            raise InputError("--sample-size: a .npy height map needs its size X,Y in m")
        try:
            h = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"--sample: {path.name}: not a NumPy array file ({exc})") from None
        return from_height(path.stem, h, size)
    from afmgen.imaging.gwyddion import read_field  # noqa: PLC0415

    h, xreal, yreal = read_field(path)
    return from_height(path.stem, h, size or (xreal, yreal), pixel_extent=True)


def from_height(name: str, h: np.ndarray, size: tuple[float, float], pixel_extent: bool = False) -> Sample:
    """A sample of uniform material from a height map (ny, nx) [m] of lateral extent
    ``size`` (x, y) [m]: from the first to the last point, or (``pixel_extent``, as
    Gwyddion stores it) over nx, ny pixels whose centres are the grid points."""
    h = np.asarray(h, dtype=float)
    if h.ndim != 2 or min(h.shape) < 2 or not np.all(np.isfinite(h)):
        raise InputError(f"--sample: {name}: a height map must be a finite 2-D array of at least 2 x 2, got shape {h.shape}")
    sx, sy = _pair("size", size)
    ny, nx = h.shape
    dx, dy = (sx / nx, sy / ny) if pixel_extent else (sx / (nx - 1), sy / (ny - 1))
    span_x, span_y = (nx - 1) * dx, (ny - 1) * dy
    return Sample(name, h, np.ones_like(h), np.ones_like(h), -span_x / 2, -span_y / 2, dx, dy,
                  {"kind": "file", "file": name, "size": (sx, sy), "points": (nx, ny)})
