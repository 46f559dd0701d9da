"""`afmgen plot RUN.npz`: the standard panels of a saved run, and the drawing helpers the
report's figures share (the model tag of titles, legends off the data, the zoom past an
observer's peaking).

Panels (``--channels``, default all that the run has): tip position x_t with its
reference, piezotube x_p, tip error e_1, input u, force f_ts, and for output-feedback runs
the estimates (x^_t, v^_t, x^_p, v^_p, f^, sigma^_1) beside the true states. Units: nm,
mm/s, V, nN, µs. A run without the arrays ``x_ref``/``e_1`` (files written before they
were added) gets e_1 recomputed from its reference when that can be known (zero
reference; raster reference of meta.reference_parameters, or of the model file, found by
name and sha256 beside the .npz, in the working folder or in models/), else the tip
position alone is shown; the title says which.
"""

from __future__ import annotations

import hashlib
import json
import os
import textwrap
import zipfile
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.transforms as mtransforms  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from afmgen.errors import InputError  # noqa: E402
from afmgen.files import check_out_file, write_atomic  # noqa: E402
from afmgen.paths import DEFAULT_MODEL  # noqa: E402
from afmgen.physics.model import raster_reference  # noqa: E402
from afmgen.run.result import Result  # noqa: E402

AXES = ("x", "y", "z")
US = 1e6  # s -> µs
NM = 1e9  # m -> nm (and N -> nN)
MM = 1e3  # m/s -> mm/s
CHANNELS = ("tip", "piezo", "error", "u", "force", "estimates")
FORMATS = (".png", ".pdf", ".svg")
DPI = 110


# ---------------------------------------------------------------------------------------
# helpers shared with afmgen.report.figures


def model_tag(name: str | None, sha256: str | None) -> str:
    """'model NAME (sha256 0123456789ab)': what every figure's title or footer names."""
    if not name:
        return "model not given"
    return f"model {name}" + (f" (sha256 {sha256[:12]})" if sha256 else "")


def legend_outside(ax, **kw):
    """The axis' legend to the right of its plot area (constrained layout makes room)."""
    if not ax.get_legend_handles_labels()[0]:
        return None
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=kw.pop("fontsize", 8), **kw)


@dataclass(frozen=True)
class Peaking:
    """An estimate's initial excursion far beyond the true state (observer peaking), in
    the panel's units: its extreme ``y`` at ``t``, the time ``settled`` from which the
    estimate stays within the true state's band, and ``ylim``, the range of the true state
    over the whole span and of the estimate from ``settled`` on (5 % margin)."""

    t: float
    y: float
    settled: float
    ylim: tuple[float, float]


def peaking(t: np.ndarray, truth: np.ndarray | None, est: np.ndarray, factor: float = 4.0) -> Peaking | None:
    """The peaking of ``est`` against ``truth`` (1-D, sampled at ``t``), or None when there
    is nothing to zoom past: the estimate stays within the true state's band widened by
    its own span on each side, or it settles only in the second half of the samples (then
    its excursion is the data, not a start-up transient), or the whole range is less than
    ``factor`` times the zoomed one. Without ``truth``, the band is that of the estimate's
    own second half."""
    t, est = np.asarray(t, dtype=float), np.asarray(est, dtype=float)
    truth = None if truth is None else np.asarray(truth, dtype=float)
    ok = np.isfinite(est) & np.isfinite(t) & (True if truth is None else np.isfinite(truth))
    if ok.sum() < 4:
        return None
    t, est = t[ok], est[ok]
    band = est[len(est) // 2:] if truth is None else truth[ok]
    lo, hi = float(band.min()), float(band.max())
    w = max(hi - lo, 1e-3 * max(abs(lo), abs(hi)), 1e-300)
    outside = (est < lo - w) | (est > hi + w)
    if not outside.any():
        return None
    k = int(np.nonzero(outside)[0][-1]) + 1
    if k > len(est) // 2:
        return None
    tail = est[k:]
    zlo, zhi = min(lo, float(tail.min())), max(hi, float(tail.max()))
    pad = 0.05 * max(zhi - zlo, w)
    zlo, zhi = zlo - pad, zhi + pad
    full = max(float(est.max()), hi) - min(float(est.min()), lo)
    if full < factor * (zhi - zlo):
        return None
    j = int(np.argmax(np.abs(est - 0.5 * (lo + hi))))
    return Peaking(float(t[j]), float(est[j]), float(t[k]), (zlo, zhi))


def show_peaking(ax, t, truth, est, label: str, unit: str, color=None) -> Peaking | None:
    """Zoom ``ax`` to the data after the estimate's peaking (if it peaks) and say where the
    peak went: a marker on the axis edge at its time and an annotation under the axis with
    its extreme value and time (the annotation's ``xy`` is the peak itself, in data units).
    ``t`` in µs, ``truth`` and ``est`` in ``unit``."""
    p = peaking(t, truth, est)  # truth None: the estimate's own second half is the band
    if p is None:
        return None
    edge = p.ylim[1] if p.y > p.ylim[1] else p.ylim[0]
    ax.scatter([p.t], [edge], marker="^" if p.y > p.ylim[1] else "v", s=36, color=color or "tab:red", clip_on=False,
               zorder=5, label=f"{label}: peak off scale")
    below = mtransforms.offset_copy(ax.transAxes, fig=ax.figure, x=0, y=-34, units="points")
    ax.annotate(f"{label} peaks at {p.y:.3g} {unit}, t = {p.t:.3g} µs (off scale);\nzoomed to the data from t = {p.settled:.3g} µs",
                xy=(p.t, p.y), xycoords="data", xytext=(0.5, 0.0), textcoords=below, ha="center", va="top", fontsize=7,
                color=color or "tab:red", annotation_clip=False, gid="peaking")
    ax.set_ylim(*p.ylim)
    return p


def peaking_annotations(ax) -> list:
    """The peaking annotations ``show_peaking`` put on ``ax``."""
    return [a for a in ax.texts if a.get_gid() == "peaking"]


# ---------------------------------------------------------------------------------------
# reading a run


@dataclass
class Run:
    """A saved run (or a :class:`afmgen.run.result.Result` in memory, ``path`` None): its
    arrays (SI), meta, and the tip error with where it came from."""

    path: Path | None
    arrays: dict[str, np.ndarray]
    meta: dict
    e_1: np.ndarray | None  # (N, 3) m, or None when it cannot be known
    e_1_source: str  # words for the title
    x_ref: np.ndarray | None  # (N, 3) m, recorded or recomputed
    model: object = None  # the ModelFile, when it was needed and found (old files, sigma_1)

    @property
    def t(self) -> np.ndarray:
        return self.arrays["t"]

    @property
    def fault_t(self) -> float | None:
        """Time of the fault [s] for a truncated run (meta.fault.t, else the last row)."""
        if not self.meta.get("truncated"):
            return None
        fault = self.meta.get("fault")
        if isinstance(fault, dict) and isinstance(fault.get("t"), (int, float)) and np.isfinite(fault["t"]):
            return float(fault["t"])
        return float(self.t[-1])

    @property
    def span(self) -> tuple[float, float]:
        """[first row, last row or fault time] [s]."""
        end = float(self.t[-1])
        if self.fault_t is not None:
            end = max(end, self.fault_t)
        return float(self.t[0]), end


_COLUMNS = {"t": 1, "x_t": 3, "x_p": 3, "u": 3, "f_ts": 1}  # required
_OPTIONAL = {"v_t": 3, "v_p": 3, "x_ref": 3, "v_ref": 3, "e_1": 3, "xhat_t": 3, "vhat_t": 3, "xhat_p": 3, "vhat_p": 3,
             "f_hat": 1, "sigma_1": 3}


def load_run(path: str | Path) -> Run:
    """Read an .npz written by afmgen (``write_npz``); InputError naming ``run`` and the
    constraint otherwise."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"run: {str(path)!r} does not exist")
    if path.is_dir():
        raise InputError(f"run: {str(path)!r} is a folder, not an .npz file")
    try:
        data = np.load(path, allow_pickle=False)
        if not hasattr(data, "files"):  # a single .npy array
            raise InputError(f"run: {str(path)!r} is not an .npz file (it holds a single .npy array)")
        with data:
            raw = {k: data[k] for k in data.files}
    except InputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        if isinstance(exc, OSError) and exc.strerror:
            raise InputError(f"run: cannot read {str(path)!r} ({exc.strerror})") from None
        raise InputError(f"run: {str(path)!r} is not an .npz file") from None
    if "meta" not in raw:
        raise InputError(f"run: {str(path)!r} has no 'meta' array (not a run written by afmgen)")
    try:
        meta = json.loads(str(raw.pop("meta")))
    except (ValueError, TypeError):
        meta = None
    if not isinstance(meta, dict) or not isinstance(meta.get("scenario"), str):
        raise InputError(f"run: {str(path)!r}: 'meta' is not afmgen's JSON object with a scenario")
    arrays = {}
    for key, cols in {**_COLUMNS, **_OPTIONAL}.items():
        if key not in raw:
            if key in _COLUMNS:
                raise InputError(f"run: {str(path)!r} has no array {key!r}")
            continue
        a = raw[key]
        if a.dtype.kind not in "fiu":
            raise InputError(f"run: {str(path)!r}: array {key!r} is not numeric")
        arrays[key] = a.astype(float)
    n = arrays["t"].shape[0] if arrays["t"].ndim == 1 else -1
    if n < 0:
        raise InputError(f"run: {str(path)!r}: array 't' must have shape (N,), got {arrays['t'].shape}")
    for key, a in arrays.items():
        cols = {**_COLUMNS, **_OPTIONAL}[key]
        want = (n,) if cols == 1 else (n, 3)
        if a.shape != want:
            raise InputError(f"run: {str(path)!r}: array {key!r} must have shape {want} like 't', got {a.shape}")
    if n == 0:
        fault = meta.get("fault")
        t_f = fault.get("t") if isinstance(fault, dict) else None
        why = f" (the run faulted at t = {t_f:g} s: {meta.get('status')})" if isinstance(t_f, (int, float)) else ""
        raise InputError(f"run: {str(path)!r} has no recorded rows{why}")
    if not np.all(np.isfinite(arrays["t"])):
        raise InputError(f"run: {str(path)!r}: array 't' holds non-finite times")
    needs_model = ("e_1" not in arrays and "x_ref" not in arrays and meta.get("reference") == "raster"
                   and not isinstance(meta.get("reference_parameters"), dict)) or "sigma_1" in arrays
    model = _model_file(path, meta) if needs_model else None
    x_ref, e_1, source = _tip_error(arrays, meta, model)
    return Run(path, arrays, meta, e_1, source, x_ref, model)


def run_of(result: Result) -> Run:
    """The :class:`Run` of a Result in memory (what ``afmgen.simulate`` and
    ``simulate_sampled`` return): the arrays its .npz would hold, its meta and its
    recorded tip error. InputError when it has no recorded rows."""
    arrays = {k: np.asarray(a, dtype=float) for k, a in result.arrays().items() if k in _COLUMNS or k in _OPTIONAL}
    if len(arrays["t"]) == 0:
        raise InputError(f"run: the result of {result.meta.get('scenario', '?')} has no recorded rows")
    model = _model_file(None, result.meta) if "sigma_1" in arrays else None
    x_ref, e_1, source = _tip_error(arrays, result.meta, model)
    return Run(None, arrays, result.meta, e_1, source, x_ref, model)


_RASTER = ("amplitude_x", "line_period", "line_step_y")


def _tip_error(a: dict, meta: dict, model) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """(x_ref, e_1, where e_1 came from) of a run, recorded or recomputed."""
    x_t = a["x_t"]
    if "e_1" in a:
        return a.get("x_ref", x_t - a["e_1"]), a["e_1"], "e_1 as recorded"
    if "x_ref" in a:
        return a["x_ref"], x_t - a["x_ref"], "e_1 = x_t - x_ref (recorded x_ref)"
    reference = meta.get("reference")
    if reference == "zero":
        return np.zeros_like(x_t), x_t.copy(), "e_1 = x_t (zero reference; the file has no e_1)"
    rp = meta.get("reference_parameters")
    if reference == "raster" and isinstance(rp, dict) and all(isinstance(rp.get(k), (int, float)) for k in _RASTER):
        ref = np.column_stack(raster_reference(a["t"], *(float(rp[k]) for k in _RASTER), np))[:, 0:3]
        return ref, x_t - ref, "e_1 = x_t - raster reference of meta.reference_parameters (recomputed; the file has no e_1)"
    if reference == "raster":
        if model is not None:
            ras, name = model.raster, model.name
            ref = np.column_stack(raster_reference(a["t"], ras.amplitude_x, ras.line_period, ras.line_step_y, np))[:, 0:3]
            return ref, x_t - ref, f"e_1 = x_t - raster reference of {name} (recomputed; the file has no e_1)"
        why = f"model file {meta.get('model_file')!r} with its sha256 not found"
    else:
        why = f"reference {reference!r} unknown"
    return None, None, f"e_1 unknown ({why}): x_t shown instead"


def _model_file(path: Path | None, meta: dict):
    """The run's model file (ModelFile), if a file of that name and sha256 is beside the
    run (when it has a file), in the working folder or in the repository's models/; else
    None."""
    from afmgen.modelfile.schema import load_model  # noqa: PLC0415  (only for old files)

    name, sha = meta.get("model_file"), meta.get("model_sha256")
    if not isinstance(name, str) or not isinstance(sha, str) or not name or Path(name).name != name:
        return None  # a file name, not a path (a variant of with_changes, "thesis.toml [label]", finds no file)
    for folder in ([] if path is None else [path.parent]) + [Path.cwd(), DEFAULT_MODEL.parent]:
        candidate = folder / name
        try:
            if candidate.is_file() and hashlib.sha256(candidate.read_bytes()).hexdigest() == sha:
                return load_model(candidate)
        except (OSError, InputError):
            continue
    return None


# ---------------------------------------------------------------------------------------
# arguments


def parse_window(text: str | tuple | None) -> tuple[float, float] | None:
    """'T0,T1' (or a pair) in seconds -> (T0, T1); InputError naming --window otherwise."""
    if text is None:
        return None
    parts = list(text) if isinstance(text, (tuple, list)) else str(text).split(",")
    text = ",".join(map(str, parts))
    try:
        if len(parts) != 2:
            raise ValueError
        t0, t1 = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(f"--window: must be T0,T1 (two numbers, seconds), got {text!r}") from None
    if not (np.isfinite(t0) and np.isfinite(t1)):
        raise InputError(f"--window: T0 and T1 must be finite, got {text!r}")
    if t0 >= t1:
        raise InputError(f"--window: T0 must be < T1, got {text!r}")
    return t0, t1


def parse_channels(text: str | None) -> tuple[str, ...] | None:
    """'tip,u,...' -> the channels, in the order given; InputError naming --channels."""
    if text is None:
        return None
    names = [c.strip() for c in str(text).split(",")]
    for c in names:
        if c not in CHANNELS:
            raise InputError(f"--channels: each must be one of {', '.join(CHANNELS)}, got {c!r}")
    return tuple(dict.fromkeys(names))


def default_out(run_path: str | Path) -> Path:
    """The run's .npz with the suffix .png."""
    return Path(run_path).with_suffix(".png")


def check_plot_out(path: str | Path) -> Path:
    """An image path that can be written (InputError naming --out otherwise)."""
    return check_out_file(path, FORMATS)


def _check_window(run: Run, window) -> tuple[float, float]:
    t_start, t_stop = run.span
    if window is None:
        return t_start, t_stop
    t0, t1 = window
    tol = 1e-9 * max(abs(t_stop - t_start), abs(t_stop), 1e-300)
    if t0 < t_start - tol or t1 > t_stop + tol:
        raise InputError(f"--window: must lie within the run, [{t_start:g}, {t_stop:g}] s, got {t0:g},{t1:g}")
    rows = int(np.count_nonzero((run.t >= t0) & (run.t <= t1)))
    if rows < 2:
        dt_row = (t_stop - t_start) / max(len(run.t) - 1, 1)
        raise InputError(f"--window: [{t0:g}, {t1:g}] s holds {rows} recorded row(s), needs 2 (rows every {dt_row:.3g} s)")
    return t0, t1


def _check_channels(run: Run, channels) -> tuple[str, ...]:
    has_obs = any(k in run.arrays for k in ("xhat_t", "xhat_p", "f_hat"))
    if channels is None:
        return tuple(c for c in CHANNELS if c != "estimates" or has_obs)
    if "estimates" in channels and not has_obs:
        raise InputError(f"--channels: estimates: the run ({run.meta['scenario']}) has no observer estimates")
    return channels


# ---------------------------------------------------------------------------------------
# panels


@dataclass(frozen=True)
class Curve:
    label: str
    y: np.ndarray  # (N, 3) or (N,), panel units
    style: dict


@dataclass(frozen=True)
class Panel:
    name: str  # the axes' label: "<name>" or "<name>:<axis>"
    title: str
    ylabel: str
    unit: str
    curves: tuple[Curve, ...]
    zoom: bool = False  # curves[0] is the true state, curves[1] its estimate: zoom past the peaking

    @property
    def per_axis(self) -> bool:
        return self.curves[0].y.ndim == 2


SOLID, DASHED = {}, {"linestyle": "--"}


def panels(run: Run, channels) -> list[Panel]:
    """The panels of ``channels``, in order, with their curves in panel units (SI times
    the unit's scale)."""
    a = run.arrays
    out = []
    for ch in channels:
        if ch == "tip":
            curves = [Curve("x_t", a["x_t"] * NM, SOLID)]
            if run.x_ref is not None:
                curves.append(Curve("reference x_ref", run.x_ref * NM, DASHED))
            out.append(Panel("tip", "tip position x_t", "x_t [nm]", "nm", tuple(curves)))
        elif ch == "piezo":
            out.append(Panel("piezo", "piezotube position x_p", "x_p [nm]", "nm", (Curve("x_p", a["x_p"] * NM, SOLID),)))
        elif ch == "error":
            if run.e_1 is not None:
                out.append(Panel("error", "tip error e_1 = x_t - x_ref", "e_1 [nm]", "nm", (Curve("e_1", run.e_1 * NM, SOLID),)))
            else:
                out.append(Panel("error", "tip error unknown: tip position x_t", "x_t [nm]", "nm",
                                 (Curve("x_t (e_1 unknown)", a["x_t"] * NM, SOLID),)))
        elif ch == "u":
            out.append(Panel("u", "input u", "u [V]", "V", (Curve("u", a["u"], SOLID),)))
        elif ch == "force":
            out.append(Panel("force", "tip-sample force f_ts (z)", "f_ts [nN]", "nN", (Curve("f_ts", a["f_ts"] * NM, SOLID),)))
        elif ch == "estimates":
            for key, true, scale, sym, unit, what in (("xhat_t", "x_t", NM, "x_t", "nm", "tip position"),
                                                      ("vhat_t", "v_t", MM, "v_t", "mm/s", "tip velocity"),
                                                      ("xhat_p", "x_p", NM, "x_p", "nm", "piezotube position"),
                                                      ("vhat_p", "v_p", MM, "v_p", "mm/s", "piezotube velocity"),
                                                      ("f_hat", "f_ts", NM, "f_ts", "nN", "force (z)")):
                if key in a and true in a:
                    est = "f^" if key == "f_hat" else f"{sym[0]}^_{sym[2]}"
                    out.append(Panel(f"estimates/{key}", f"{what} {sym} and its estimate {est}", f"{sym}, {est} [{unit}]", unit,
                                     (Curve(sym, a[true] * scale, SOLID), Curve(est, a[key] * scale, DASHED)), zoom=True))
            if "sigma_1" in a:
                if run.model is not None:  # sigma^_1 estimates M_p^-1 K_t x_1t
                    from afmgen.physics.model import axes_from_model  # noqa: PLC0415

                    k = np.array([ax.k_t / ax.m_p for ax in axes_from_model(run.model.plant)[0]])
                    out.append(Panel("estimates/sigma_1", "M_p^-1 K_t x_t and its estimate sigma^_1",
                                     "sigma_1 [m/s^2]", "m/s^2",
                                     (Curve("M_p^-1 K_t x_t", k * a["x_t"], SOLID), Curve("sigma^_1", a["sigma_1"], DASHED)), zoom=True))
                else:  # no model file: the estimate alone, zoomed past its start-up by its own second half
                    out.append(Panel("estimates/sigma_1", "cascade's virtual output sigma^_1", "sigma^_1 [m/s^2]", "m/s^2",
                                     (Curve("sigma^_1", a["sigma_1"], DASHED),), zoom=True))
    return out


def title(run: Run, window=None) -> str:
    m = run.meta
    obs = f", {m['observer']} observer" if m.get("observer") else ""
    head = f"{m['scenario']} ({m.get('controller', '?')} control{obs}), {model_tag(m.get('model_file'), m.get('model_sha256'))}"
    parts = [f"reference {m.get('reference', '?')}"]
    if isinstance(m.get("integrator"), str) and isinstance(m.get("dt"), (int, float)):
        parts.append(f"{m['integrator']} dt = {m['dt']:g} s")
    parts.append(run.e_1_source)
    lines = [head, ", ".join(parts)]
    if m.get("truncated"):
        lines += textwrap.wrap(f"TRUNCATED at t = {run.fault_t * US:.4g} µs (dotted red line), rows up to the fault: "
                               f"{m.get('status', 'fault')}", 150)
    if window is not None:
        lines.append(f"window {window[0] * US:.4g} .. {window[1] * US:.4g} µs")
    return "\n".join(lines)


def figure(run: Result | Run | str | Path, window: tuple[float, float] | None = None, channels=None) -> Figure:
    """The figure of a run (a Result as ``afmgen.simulate`` returns it, a :class:`Run`, or
    the path of an .npz that ``write_npz`` wrote): one row per panel, the three
    axes (x, y, z) side by side where the quantity has them; lines in panel units, x in µs,
    limited to ``window`` [s] (default: the run's span). Each axes is labelled with its
    panel name (``ax.get_label()``: "tip:x", "force", "estimates/xhat_t:z", ...); its
    lines are the panel's curves in order, then the fault marker of a truncated run (whose
    default x range ends 3 % of the span after the fault)."""
    if isinstance(run, Result):
        run = run_of(run)
    elif isinstance(run, (str, os.PathLike)):
        run = load_run(run)
    elif not isinstance(run, Run):
        raise TypeError(f"figure: run must be a Result, a Run or the path of an .npz, got {type(run).__name__}")
    t0, t1 = _check_window(run, window)
    channels = _check_channels(run, channels)
    rows = panels(run, channels)
    mask = (run.t >= t0) & (run.t <= t1)
    t = run.t[mask] * US
    fault = run.fault_t
    # the whole of a truncated run: 3 % more beyond the fault, so its line stands off the frame
    x_end = t1 + 0.03 * (t1 - t0) if window is None and fault is not None else t1
    fig = Figure(figsize=(15, 1.0 + 2.7 * len(rows)), layout="constrained")
    grid = fig.add_gridspec(len(rows), 3)
    for r, p in enumerate(rows):
        axes = [fig.add_subplot(grid[r, i]) for i in range(3)] if p.per_axis else [fig.add_subplot(grid[r, :])]
        for i, ax in enumerate(axes):
            ax.set_label(f"{p.name}:{AXES[i]}" if p.per_axis else p.name)
            for c in p.curves:
                y = c.y[mask, i] if p.per_axis else c.y[mask]
                ax.plot(t, y, label=c.label, **c.style)
            if fault is not None and t0 <= fault <= t1:
                ax.axvline(fault * US, color="tab:red", linestyle=":", linewidth=1.5, label=f"fault at t = {fault * US:.4g} µs")
            ax.set_xlim(t0 * US, x_end * US)
            if p.zoom:
                ys = [c.y[mask, i] if p.per_axis else c.y[mask] for c in p.curves]
                truth, est = (None, ys[0]) if len(ys) == 1 else ys[:2]
                show_peaking(ax, t, truth, est, p.curves[-1 if len(ys) == 1 else 1].label, p.unit, color="tab:orange")
            ax.set_title(f"{p.title}, {AXES[i]} axis" if p.per_axis else p.title, fontsize=10)
            ax.set_xlabel("t [µs]")
            ax.set_ylabel(p.ylabel)
            ax.grid(alpha=0.3)
        legend_outside(axes[-1])
    fig.suptitle(title(run, None if window is None else (t0, t1)), fontsize=11)
    return fig


def save(fig: Figure, path: Path) -> Path:
    """Write ``fig`` to ``path`` atomically (the format from its suffix)."""
    try:
        write_atomic(path, lambda fh: fig.savefig(fh, format=path.suffix.lower()[1:], dpi=DPI))
    except OSError as exc:
        raise InputError(f"--out: cannot write in {str(path.parent)!r} ({exc.strerror})") from None
    return path


def plot(run_path: str | Path, window: str | tuple | None = None, channels: str | tuple | None = None,
         out: str | Path | None = None) -> Path:
    """`afmgen plot`: check every argument (the output path first), draw, write. Nothing
    is written when an argument is bad (InputError)."""
    out = check_plot_out(default_out(run_path) if out is None else out)
    window = parse_window(window)
    channels = parse_channels(channels if channels is None or isinstance(channels, str) else ",".join(channels))
    run = load_run(run_path)
    if Path(out).resolve() == run.path.resolve():
        raise InputError(f"--out: {str(out)!r} is the run itself")
    return save(figure(run, window, channels), out)
