"""Scan a sample: one raster frame of a scenario over a sample, and the image it makes.

``scan(model, scenario, sample, size, pixels, line_rate, mode)`` dilates the sample by the
tip sphere, hands the grid to the generated imaging loop (afmgen.design.loop, scan
kernels; the grid is data, one build serves every sample), runs the frame (settling at
the first pixel, then a trace and a retrace per line) and samples the loop at every
pixel centre. The topography channel is the z reference the loop produced, as an
instrument reports it: the surface height under the tip in gap mode (the ideal gap
sensor's reading), the force loop's output in force mode; the z-piezo position is a
channel too. Conventions and approximations: docs/imaging.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from afmgen import abi
from afmgen.design.loop import SCAN_MODES
from afmgen.errors import InputError
from afmgen.imaging.dilation import footprint_radius, timed_dilate
from afmgen.imaging.samples import Sample
from afmgen.physics.model import axes_from_model, raster_voltage_need, shortest_line_period
from afmgen.run.request import resolve
from afmgen.run.runtime import Result, run, saturation_bound
from afmgen.modelfile.types import ModelFile

CHANNELS = {  # name -> (unit, title)
    "topography": ("m", "Topography (z reference)"),
    "z_piezo": ("m", "z-piezo position x_p,z"),
    "error": ("m", "Error"),  # gap error [m] (gap mode) or force error [N] (force mode): unit set per frame
    "force": ("N", "Tip-sample force f_ts"),
    "u_z": ("V", "z piezo voltage u_z"),
    "f_hat": ("N", "Force estimate"),
    "xhat_tz": ("m", "Tip height estimate"),
}


@dataclass(eq=False)
class Frame:
    """A scanned frame: ``channels[name]`` (2, M, N) (trace, retrace; row j = line j at
    ``y[j]``, column i at ``x[i]``, metres from the frame's centre), ``units``, the
    dilated true surface ``truth`` (M, N) [m] at the pixel centres, ``metrics`` and
    ``meta``; ``result`` is the loop's run."""

    channels: dict[str, np.ndarray]
    units: dict[str, str]
    titles: dict[str, str]
    x: np.ndarray
    y: np.ndarray
    truth: np.ndarray
    material: np.ndarray
    meta: dict
    metrics: dict = field(default_factory=dict)
    result: Result | None = None

    @property
    def size(self) -> tuple[float, float]:
        return self.meta["size"][0], self.meta["size"][1]


def surface_at(grid: np.ndarray, geometry, px, py) -> np.ndarray:
    """The bilinear interpolation of ``grid`` (k, ny, nx) at the points (px, py) [m], edge
    values held outside: (k, n) (the same rule as the generated loop's)."""
    x0, y0, dx, dy = geometry
    nx, ny = grid.shape[2], grid.shape[1]
    fx = np.clip((np.asarray(px) - x0) / dx, 0.0, nx - 1.0)
    fy = np.clip((np.asarray(py) - y0) / dy, 0.0, ny - 1.0)
    i = np.minimum(fx.astype(int), nx - 2)
    j = np.minimum(fy.astype(int), ny - 2)
    tx, ty = fx - i, fy - j
    g = grid
    return ((1 - ty) * ((1 - tx) * g[:, j, i] + tx * g[:, j, i + 1]) + ty * ((1 - tx) * g[:, j + 1, i] + tx * g[:, j + 1, i + 1]))


def _positive(name: str, value, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise InputError(f"{name}: must be a finite number > 0 {unit}, got {value!r}")
    return float(value)


_LENGTHS = (("nm", 1e-9), ("um", 1e-6))  # the units a frame size given by mistake is likely in


def _covers(sample: Sample, X: float, Y: float, M: int) -> bool:
    """Whether the sample covers a frame X x Y [m] of M lines (its last line is at (M - 1)/M Y)."""
    W, H = sample.size
    return X <= W * (1 + 1e-12) and Y * (M - 1) / M <= H * (1 + 1e-12)


def _outside_hint(sample: Sample, X: float, Y: float, M: int) -> str:
    """What to change when the frame X x Y [m] is larger than the sample: the frame's unit
    when it looks given in nm or um, else how to enlarge a built-in sample or a sample
    file (the same grid spacing), or to scan a smaller frame of a measured one."""
    if X >= 1e-3 or Y >= 1e-3:  # no AFM frame is a millimetre wide
        units = [(u, f) for u, f in _LENGTHS if min(X, Y) * f >= 1e-9] or [_LENGTHS[-1]]  # a frame of a nm or more
        unit, f = next(((u, f) for u, f in units if _covers(sample, X * f, Y * f, M)), units[0])
        given = f"{X:g} {unit}" if X == Y else f"{X:g} {unit} x {Y:g} {unit}"
        metres = f"{X * f:g} m" if X == Y else f"{X * f:g} m x {Y * f:g} m"
        return f"given in {unit}? {given} = {metres}"
    p = sample.params
    W, H = sample.size
    w, h = max(W, X), max(H, Y)
    nx, ny = (math.ceil(w / sample.dx * (1 - 1e-9)) + 1, math.ceil(h / sample.dy * (1 - 1e-9)) + 1)
    grid = f"the same {sample.dx:.3g} m x {sample.dy:.3g} m grid" if sample.dx != sample.dy else f"the same {sample.dx:.3g} m grid"
    if p.get("kind") == "file":
        return f"scan a smaller --size (the measured sample covers {W:g} m x {H:g} m)"
    if "file" in p:
        return f"enlarge the sample in {p['file']}: size = [{w:g}, {h:g}] and points = [{nx}, {ny}] in its [sample] table ({grid})"
    from afmgen.imaging.samples import KINDS  # noqa: PLC0415

    kind = p["kind"]
    own = [f"{k}={p[k]!r}" for k, (d, _) in KINDS[kind].items() if p[k] != d]
    spec = ",".join([*own, f"size={w:g},{h:g}", f"points={nx},{ny}"])
    return f"enlarge the sample: --sample {kind}:{spec} ({grid})"


def plan(model: ModelFile, scenario: str, sample: Sample, size, pixels, line_rate: float, mode: str,
         dt: float | None = None) -> dict:
    """The frame's timing and geometry, checked (InputError naming the argument): the
    step dt [s] (a whole number k of steps per half pixel, at most the requested dt),
    the settling time, the rows of every pixel centre, and the grid in the loop's
    coordinates."""
    if mode not in SCAN_MODES:
        raise InputError(f"--mode: must be one of {', '.join(SCAN_MODES)}, got {mode!r}")
    if model.scan is None:
        raise InputError(f"{model.name}: scan: needs a [scan] section (force_setpoint, k_i, k_p, settle)")
    X, Y = (_positive("--size", v, "m") for v in size)
    N, M = pixels
    for v in (N, M):
        if isinstance(v, bool) or not isinstance(v, int) or v < 2:
            raise InputError(f"--pixels: must be integers >= 2, got {pixels!r}")
    rate = _positive("--line-rate", line_rate, "Hz")
    sc = model.scenario(scenario)
    dt_req = _positive("--dt", sc.options.dt if dt is None else dt, "s")
    # the sample must cover the frame, at the resolution of its pixels
    W, H = sample.size
    if not _covers(sample, X, Y, M):
        raise InputError(f"--size: the frame {X:g} m x {Y:g} m is outside the sample ({W:g} m x {H:g} m): "
                         f"{_outside_hint(sample, X, Y, M)}")
    if sample.dx > X / N * (1 + 1e-9) or sample.dy > Y / M * (1 + 1e-9):
        raise InputError(f"--sample: its grid ({sample.dx:.3g} m x {sample.dy:.3g} m) is coarser than the scan's pixels "
                         f"({X / N:.3g} m x {Y / M:.3g} m): give the sample more points or the scan fewer pixels")
    T = 1.0 / rate
    need = raster_voltage_need(model.plant, X / 2, T)  # the same triangle as the raster reference's
    if need > model.amplifier.u_max[0]:
        raise InputError(f"--line-rate: {rate:g} Hz over {X:g} m needs at least {need:.4g} V on x "
                         f"((k_p A + c_p v)/T with A = X/2, v = 4 A x line rate), beyond amplifier.u_max = {model.amplifier.u_max[0]:g} V; "
                         f"use a line rate <= {1 / shortest_line_period(model.plant, X / 2, model.amplifier.u_max[0]):.3g} Hz")
    half_pixel = T / (4 * N)  # a line: trace and retrace of N pixels each
    k = max(1, math.ceil(half_pixel / dt_req * (1 - 1e-12)))
    step = half_pixel / k
    settle_rows = max(1, math.ceil(model.scan.settle / half_pixel * (1 - 1e-12)))
    rows = settle_rows + 4 * N * M
    i = np.arange(N)
    trace = settle_rows + (4 * N) * np.arange(M)[:, None] + (2 * i + 1)[None, :]
    retrace = settle_rows + (4 * N) * np.arange(M)[:, None] + (2 * N + 2 * (N - 1 - i) + 1)[None, :]
    y_mid = Y * (M - 1) / (2 * M)  # the loop's y* runs from 0; the frame's centre is at y* = y_mid
    return {"X": X, "Y": Y, "N": N, "M": M, "T": T, "k": k, "dt": step, "settle": settle_rows * half_pixel,
            "rows": rows, "trace": trace, "retrace": retrace, "y_mid": y_mid,
            "x": -X / 2 + (i + 0.5) * X / N, "y": np.arange(M) * Y / M - y_mid}


def scan(model: ModelFile, scenario: str, sample: Sample, size, pixels, line_rate: float, mode: str = "gap",
         dt: float | None = None, progress: bool = False, force: bool = False, integrator: str | None = None) -> Frame:
    """One frame of ``scenario`` over ``sample``: ``size`` (X, Y) [m], ``pixels`` (N, M),
    ``line_rate`` [Hz] (lines of trace and retrace per second), ``mode`` "gap" or
    "force", ``dt`` [s] the step of a fixed-step method (default: the scenario's; the
    adaptive etd3 and auto take the row spacing, half a pixel, as etd3's largest step),
    ``integrator`` the method (default: the scenario's)."""
    t0 = time.perf_counter()
    pl = plan(model, scenario, sample, size, pixels, line_rate, mode, dt)
    sc = model.scenario(scenario)
    h_dil, dilation_s = timed_dilate(sample.height, sample.dx, sample.dy, model.plant.r_t, progress=progress)
    grid = np.stack([h_dil, sample.a_A, sample.a_R])
    geometry = (sample.x0, sample.y0 + pl["y_mid"], sample.dx, sample.dy)  # in the loop's coordinates
    u_max = saturation_bound(model, "zero") if sc.observer else np.full(3, np.inf)
    p = abi.p_vector([pl["X"] / 2, pl["T"], pl["Y"] / pl["M"]], u_max, model.amplifier.u_max, settle=pl["settle"])
    req = resolve(model, scenario, t_end=pl["rows"] * pl["k"] * pl["dt"], dt=pl["dt"], record_every=pl["k"],
                  progress=progress, force=force, scan=(mode, grid, geometry, p), integrator=integrator)
    _check_start(model, sc, grid, geometry, req.x0, pl["y_mid"])
    res = run(req)
    if len(res.t) != pl["rows"] + 1:
        raise InputError(f"scan: the loop recorded {len(res.t)} rows for {pl['rows'] + 1} pixel times")
    chans = _row_channels(model, sc.observer, mode, res, surface_at(grid, geometry, res.x[:, 0], res.x[:, 1]))
    order = ["topography", "z_piezo", "error", "force", "u_z", "f_hat", "xhat_tz"]
    channels = {n: np.stack([chans[n][pl["trace"]], chans[n][pl["retrace"]]]) for n in order if n in chans}
    units = {n: CHANNELS[n][0] for n in channels}
    titles = {n: CHANNELS[n][1] for n in channels}
    if mode == "force":
        units["error"], titles["error"] = "N", "Force error (F - F_set)"
    else:
        titles["error"] = "Gap error (x_tz - h under the tip)"
    X_, Y_ = np.meshgrid(pl["x"], pl["y"] + pl["y_mid"])  # pixel centres in the loop's coordinates
    truth = surface_at(grid, geometry, X_.ravel(), Y_.ravel())
    meta = {"scenario": scenario, "controller": sc.controller, "observer": sc.observer, "mode": mode,
            "model_file": model.name, "model_sha256": model.sha256, "size": [pl["X"], pl["Y"]],
            "pixels": [pl["N"], pl["M"]], "line_rate": float(line_rate), "dt": pl["dt"], "settle": pl["settle"],
            "r_t": model.plant.r_t, "sample": {k: (list(v) if isinstance(v, tuple) else v) for k, v in sample.params.items()},
            "sample_name": sample.name, "wall_s": res.wall_s, "dilation_s": dilation_s, "steps": res.steps,
            "reach": footprint_radius(sample.height, model.plant.r_t),
            "units": {"size": "m", "line_rate": "Hz", "dt": "s", "settle": "s", "r_t": "m", "reach": "m", "wall_s": "s",
                      "dilation_s": "s", "frame_s": "s"}}
    if mode == "force":
        meta["force_loop"] = {"force_setpoint": model.scan.force_setpoint, "k_i": model.scan.k_i, "k_p": model.scan.k_p}
    frame = Frame(channels, units, titles, pl["x"], pl["y"], truth[0].reshape(pl["M"], pl["N"]),
                  truth[1].reshape(pl["M"], pl["N"]), meta, result=res)
    from afmgen.imaging.metrics import frame_metrics  # noqa: PLC0415

    frame.metrics = frame_metrics(frame)
    meta["frame_s"] = time.perf_counter() - t0  # the whole frame: checks, dilation, build or its cache, run, metrics
    return frame


def _check_start(model: ModelFile, sc, grid: np.ndarray, geometry, x0: np.ndarray, y_mid: float) -> None:
    """InputError when the tip would start in contact: the tip-dilated surface under its
    initial lateral position (x0[0], x0[1]) [m, the loop's coordinates] comes within
    simulation.contact_gap of its initial height z_b + x0[2] [m]. A tall feature near
    where the tip starts does this; the run would stop at its first step."""
    under = float(surface_at(grid[:1], geometry, [x0[0]], [x0[1]])[0, 0])
    z_b = axes_from_model(model.plant)[1].z_b
    if z_b + x0[2] - under <= sc.options.contact_gap:
        raise InputError(f"--sample: the tip-dilated surface is {under:.3g} m high where the tip starts "
                         f"(x = {x0[0]:.3g} m, y = {x0[1] - y_mid:.3g} m from the frame's centre), within "
                         f"simulation.contact_gap = {sc.options.contact_gap:g} m of the tip's starting height z_b + "
                         f"initial.x_t[z] = {z_b + x0[2]:.3g} m: the tip would start in contact; use a lower feature "
                         f"or move it away from the start (a larger sample and frame)")


def _row_channels(model: ModelFile, observer: str | None, mode: str, res: Result, under: np.ndarray) -> dict:
    """The channels at every recorded row of the frame's run (``under``: the surface
    under the tip, (3, rows))."""
    f_meas = res.arrays()["f_hat"] if observer else res.f_ts  # what the force loop reads [N]
    chans = {"z_piezo": res.x[:, 8], "force": res.f_ts, "u_z": res.u[:, 2]}
    if mode == "gap":
        chans["topography"] = under[0]  # z* = the surface under the tip
        chans["error"] = res.x[:, 2] - under[0]  # the gap's error: tip height above the surface it should hold
    else:
        sec = model.scan
        e_f = np.clip(f_meas - sec.force_setpoint, -sec.force_error_limit, sec.force_error_limit)
        chans["topography"] = res.x[:, -1] + sec.k_p * e_f  # z* = zeta + k_p e
        chans["error"] = f_meas - sec.force_setpoint
    if observer:
        chans["f_hat"] = f_meas
        chans["xhat_tz"] = res.arrays()["xhat_t"][:, 2]
    return chans
