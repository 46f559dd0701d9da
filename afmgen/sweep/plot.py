"""Sweep stage, the pictures of a stored sweep (``afmgen sweep --plot``, ``afmgen plot DIR``).

* one swept parameter: each metric against it, one curve per scenario;
* two or more: heat maps over the first two parameters, one row per scenario (converged,
  settling time, peak |e_1|), the other parameters reduced (all converged, the worst
  value);
* a Monte Carlo: histograms of each metric, one per scenario, with the converged count.

Per-axis metrics (settling time, peaks, ...) show one axis: their largest over x, y
and z (``axis="max"``, the default: the worst axis of each run), or the axis asked for
(``"x"``, ``"y"``, ``"z"``: ``--axis``), whose figures are named with the axis, so both
views can sit side by side. Units are in every label; the files go to ``DIR/figures/``
and are written atomically.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from afmgen.errors import InputError
from afmgen.files import write_atomic

FIGURES = "figures"
AXIS_CHOICES = ("x", "y", "z", "max")  # the view of a per-axis metric: one axis, or the largest of the three
CURVE_METRICS = ("converged", "settling_time", "peak_abs_e1", "peak_abs_u", "J_c")
MAP_METRICS = ("converged", "settling_time", "peak_abs_e1")
HIST_METRICS = ("settling_time", "peak_abs_e1", "peak_abs_u", "J_c")
SCALES = {"s": (1e6, "µs"), "m": (1e9, "nm")}  # shown units of the SI values


def _label(ds, name: str, axis: str = "max") -> str:
    var = ds[name]
    unit = var.attrs.get("units", "")
    shown = SCALES.get(unit, (1.0, unit))[1]
    text = name.replace("_", " ")
    if "axis" in var.dims:
        text = f"max over axes of {text}" if axis == "max" else f"{text}, {axis} axis"
    if name in ds.coords and var.attrs.get("relative"):
        return f"{var.attrs.get('key', name)} / model value"
    if name in ds.coords:
        return f"{var.attrs.get('key', name)} [{shown}]"
    return f"{text} [{shown}]" if shown and shown != "1" else text


def _values(ds, name: str, axis: str = "max") -> np.ndarray:
    var = ds[name]
    if "axis" in var.dims and axis != "max":
        var = var.sel(axis=axis)
    v = var.values.astype(float)
    if "axis" in var.dims:  # the largest axis; NaN where every axis is NaN (a faulted run)
        ax = var.dims.index("axis")
        v = np.where(np.all(np.isnan(v), axis=ax), np.nan, np.max(np.where(np.isnan(v), -np.inf, v), axis=ax))
    return v * SCALES.get(var.attrs.get("units", ""), (1.0, ""))[0]


def _coord(ds, name: str) -> np.ndarray:
    return ds[name].values.astype(float) * SCALES.get(ds[name].attrs.get("units", ""), (1.0, ""))[0]


def _log_axis(values: np.ndarray) -> bool:
    v = values[np.isfinite(values)]
    return len(v) > 2 and np.all(v > 0) and v.max() / v.min() > 20


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_atomic(path, lambda f: f.write(buf.getvalue()))
    return path


def _histograms(plt, ds, scen: list[str], title: str, axis: str):
    """The Monte Carlo view: a histogram of each metric, one colour per scenario."""
    metrics = [m for m in HIST_METRICS if m in ds.data_vars]
    fig, axs = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.4), squeeze=False)
    for ax, m in zip(axs[0], metrics):
        v = _values(ds, m, axis)
        for i, s in enumerate(scen):
            x = v[i][np.isfinite(v[i])]
            conv = int(ds["converged"].values[i].sum()) if "converged" in ds else None
            lab = s + (f" ({conv}/{v.shape[1]} converged)" if conv is not None else "")
            if len(x):
                ax.hist(x, bins=30, alpha=0.55, label=lab)
        ax.set_xlabel(_label(ds, m, axis))
        ax.set_ylabel("runs")
    for ax in axs[0]:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
            break
    fig.suptitle(f"Monte Carlo, {ds.sizes['run']} draws: {title}", fontsize=9)
    return fig, f"histograms{_suffix(axis)}.png"


def _curves(plt, ds, scen: list[str], p: str, title: str, axis: str):
    """The one-parameter grid's view: each metric over the parameter ``p``, one curve per scenario."""
    x = _coord(ds, p)
    metrics = [m for m in CURVE_METRICS if m in ds.data_vars]
    fig, axs = plt.subplots(1, len(metrics), figsize=(3.8 * len(metrics), 3.2), squeeze=False)
    for ax, m in zip(axs[0], metrics):
        v = _values(ds, m, axis)
        for i, s in enumerate(scen):
            ax.plot(x, v[i], "o-", ms=3, label=s)
        ax.set_xlabel(_label(ds, p))
        ax.set_ylabel(_label(ds, m, axis))
        if _log_axis(x):
            ax.set_xscale("log")
        if m != "converged" and _log_axis(v):
            ax.set_yscale("log")
    axs[0][0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    return fig, f"curves_{p}{_suffix(axis)}.png"


def _map_values(ds, m: str, i: int, axis: str = "max") -> np.ndarray:
    """Metric ``m`` of scenario ``i`` over the first two parameters (the others: all converged / the worst value)."""
    v = _values(ds, m, axis)[i]
    while v.ndim > 2:
        v = v.min(axis=-1) if m == "converged" else np.nanmax(v, axis=-1)
    return np.where(np.isfinite(v), v, np.nan)


def _map_faults(ds, i: int) -> np.ndarray:
    """The worst status of scenario ``i`` over the first two parameters (> 0: a fault or refused)."""
    faulted = ds["status"].values[i]
    while faulted.ndim > 2:
        faulted = faulted.max(axis=-1)
    return faulted


def _maps(plt, ds, scen: list[str], p1: str, p2: str, title: str, axis: str):
    """The grid's view over two parameters: a map of each metric (columns) for each scenario (rows)."""
    x, y = _coord(ds, p2), _coord(ds, p1)
    metrics = [m for m in MAP_METRICS if m in ds.data_vars]
    fig, axs = plt.subplots(len(scen), len(metrics), figsize=(4.4 * len(metrics), 3.4 * len(scen)), squeeze=False,
                            layout="constrained")
    for i, s in enumerate(scen):
        for j, m in enumerate(metrics):
            ax = axs[i][j]
            shown = _map_values(ds, m, i, axis)
            with np.errstate(divide="ignore", invalid="ignore"):
                img = np.log10(shown) if m != "converged" and _log_axis(shown.ravel()) else shown
            mesh = ax.pcolormesh(np.arange(len(x) + 1), np.arange(len(y) + 1), img,
                                 cmap="RdYlGn" if m == "converged" else "viridis", shading="flat",
                                 vmin=0 if m == "converged" else None, vmax=1 if m == "converged" else None)
            for (r, c) in zip(*np.nonzero((_map_faults(ds, i) > 0))):
                ax.text(c + 0.5, r + 0.5, "×", ha="center", va="center", fontsize=7, color="k")
            ax.set_xticks(np.arange(len(x)) + 0.5, [f"{t:.3g}" for t in x], rotation=90, fontsize=6)
            ax.set_yticks(np.arange(len(y)) + 0.5, [f"{t:.3g}" for t in y], fontsize=6)
            ax.set_xlabel(_label(ds, p2), fontsize=8)
            ax.set_ylabel(_label(ds, p1), fontsize=8)
            is_log = m != "converged" and img is not shown
            ax.set_title(f"{s}: {'log10 ' if is_log else ''}{_label(ds, m, axis)}", fontsize=8)
            fig.colorbar(mesh, ax=ax)
    fig.suptitle(f"{title}; × = fault (jump-to-contact, divergence) or refused; blank = never settled", fontsize=9)
    return fig, f"maps_{p1}_{p2}{_suffix(axis)}.png"


def _suffix(axis: str) -> str:
    return "" if axis == "max" else f"_{axis}"


def check_axis(axis: str) -> str:
    """``axis`` if it is one of AXIS_CHOICES (InputError naming --axis otherwise)."""
    if axis not in AXIS_CHOICES:
        raise InputError(f"--axis: must be one of {', '.join(AXIS_CHOICES)}, got {axis!r}")
    return axis


def draw(ds, axis: str = "max"):
    """The standard view of the sweep dataset ``ds``: (matplotlib figure, file name).
    ``axis`` chooses what per-axis metrics show: ``"max"``, the largest of x, y and z
    (the worst axis of each run), or one axis (``"x"``, ``"y"``, ``"z"``)."""
    check_axis(axis)
    import matplotlib  # noqa: PLC0415  (only the pictures need matplotlib)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    shown = "per-axis metrics: max over x, y, z" if axis == "max" else f"per-axis metrics: {axis} axis"
    title = (f"{ds.attrs.get('sweep_file_name', 'sweep')} ({ds.attrs.get('model_file', '')}, "
             f"t_end = {ds.attrs.get('t_end_s', 0):g} s; {shown})")
    scen = [str(s) for s in ds["scenario"].values]
    params = [d for d in ds["status"].dims if d not in ("scenario", "run")]
    if ds.attrs.get("kind") == "monte-carlo":
        return _histograms(plt, ds, scen, title, axis)
    if len(params) == 1:
        return _curves(plt, ds, scen, params[0], title, axis)
    return _maps(plt, ds, scen, params[0], params[1], title, axis)


def figures(ds, folder: str | Path, axis: str = "max") -> list[Path]:
    """Draw the standard views of the sweep dataset ``ds`` into ``folder/figures`` (``axis``: see :func:`draw`)."""
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, name = draw(ds, axis)
    out = Path(folder) / FIGURES
    out.mkdir(parents=True, exist_ok=True)
    files = [_save(fig, out / name)]
    plt.close(fig)
    return files
