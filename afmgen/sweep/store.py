"""Sweep stage, the results: an xarray dataset kept in a zarr store, written as runs finish.

Layout (``DIR/sweep.zarr``, zarr format 2 with consolidated metadata, so that
``xarray.open_zarr`` reads it in one step and without a warning): dimensions
``scenario``, then one per swept parameter (a grid, its values as coordinates) or
``run`` (a Monte Carlo, each parameter's draws as a coordinate on ``run``), and ``axis``
(x, y, z) for the per-axis metrics. Every metric is a variable with its ``units``;
``status`` holds the run's outcome as CF flags (``flag_values``/``flag_meanings``) and
``done`` says which runs are stored. The sweep file, its hash, the model file's name and
hash and the run settings are attributes.

The store is created in full before the first run (every value NaN / not run), its
metadata consolidated then (``.zmetadata``: runs write chunks only, never metadata, so it
stays true), then each finished batch writes its runs' values and, last, their ``done``
flags. Each chunk is
replaced atomically (the zarr local store writes a temporary file and renames it), so an
interruption loses only the runs that were not yet written, and ``--resume`` reruns
exactly the runs whose ``done`` is false.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from afmgen import __version__
from afmgen.errors import InputError
from afmgen.files import write_atomic
from afmgen.sweep.spec import AXES, METRICS, Sweep
from afmgen.sweep.worker import STATUS_NAMES

STORE, CSV, SWEEP_COPY = "sweep.zarr", "sweep.csv", "sweep.toml"


def _dims(sweep: Sweep) -> tuple[str, ...]:
    if sweep.kind == "grid":
        return ("scenario", *(p.name for p in sweep.parameters))
    return ("scenario", "run")


def template(sweep: Sweep):
    """The empty dataset of ``sweep``: coordinates, every metric unset, no run done."""
    import xarray as xr  # noqa: PLC0415  (only the sweep needs xarray)

    dims, shape = _dims(sweep), sweep.shape
    coords = {"scenario": list(sweep.scenarios), "axis": list(AXES)}
    for p in sweep.parameters:
        attrs = {"units": p.unit, "key": p.key, "key_units": p.key_unit, "relative": int(p.relative),
                 "model_value": json.dumps(p.base), "source": p.source}
        if sweep.kind == "grid":
            coords[p.name] = xr.Variable((p.name,), np.array(p.values), attrs)
        else:
            coords[p.name] = xr.Variable(("run",), np.array(p.values), attrs)
    if sweep.kind == "monte-carlo":
        coords["run"] = np.arange(sweep.samples)
    data = {
        "done": xr.Variable(dims, np.zeros(shape, dtype=bool), {"long_name": "run stored"}),
        "status": xr.Variable(dims, np.full(shape, -1, dtype=np.int8),
                              {"long_name": "outcome of the run", "flag_values": list(STATUS_NAMES),
                               "flag_meanings": " ".join(STATUS_NAMES.values())}),
    }
    for m in sweep.metrics:
        unit, per_axis, meaning = METRICS[m]
        vdims, vshape = (dims + ("axis",), shape + (3,)) if per_axis else (dims, shape)
        if m == "converged":
            arr = np.zeros(vshape, dtype=bool)
        else:
            arr = np.full(vshape, np.nan)
        data[m] = xr.Variable(vdims, arr, {"units": unit, "long_name": meaning})
    attrs = {
        "title": f"afmgen sweep {sweep.name}",
        "kind": sweep.kind,
        "sweep_file": sweep.text,
        "sweep_file_name": sweep.name,
        "sweep_sha256": sweep.sha256,
        "model_file": sweep.model.name,
        "model_sha256": sweep.model.sha256,
        "afmgen_version": __version__,
        "reference": sweep.reference,
        "t_end_s": sweep.t_end,
        "dt_s": "scenario default" if sweep.dt is None else sweep.dt,
        "integrator": sweep.integrator or "scenario default",
        "record_every": sweep.record_every or f"about {sweep.t_end:g} s / 1000",
        "samples": sweep.samples,
        "seed": -1 if sweep.seed is None else sweep.seed,
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def create(sweep: Sweep, folder: Path) -> Path:
    """Write the empty store of ``sweep`` in ``folder`` (with a copy of the sweep file):
    made in a temporary folder beside it and renamed into place, so an interruption
    leaves either no store or a whole one."""
    path = folder / STORE
    ds = template(sweep)
    encoding = {v: {"chunks": ds[v].shape} for v in ds.data_vars}
    write_atomic(folder / SWEEP_COPY, lambda f: f.write(sweep.text.encode()))
    tmp = Path(tempfile.mkdtemp(prefix=f".{STORE}.", dir=folder))
    try:
        ds.to_zarr(tmp / STORE, mode="w-", zarr_format=2, consolidated=True, encoding=encoding)
        os.rename(tmp / STORE, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def check_resumable(sweep: Sweep, folder: Path, resume: bool) -> bool:
    """Whether ``folder`` already holds this sweep's store (then it is resumed); InputError
    when it holds a store and ``resume`` is not set, or a store of another sweep or model."""
    path = folder / STORE
    if not path.exists():
        return False
    attrs = _open(path).attrs
    if not resume:
        raise InputError(f"--out: {str(folder)!r} already holds a sweep; add --resume to complete it, "
                         f"or choose another folder")
    if attrs.get("sweep_sha256") != sweep.sha256:
        same_file = attrs.get("sweep_file") == sweep.text
        what = "the model file changed since" if same_file else "the sweep file differs from the one"
        raise InputError(f"--resume: {what} the store in {str(folder)!r} was started "
                         f"({attrs.get('sweep_file_name')}); start a new folder")
    return True


def _open(path: Path, mode: str = "r"):
    import zarr  # noqa: PLC0415

    try:
        return zarr.open_group(str(path), mode=mode, zarr_format=2)
    except Exception as exc:  # a folder that is not a zarr store, or a damaged one
        raise InputError(f"--out: {str(path)!r} is not a readable sweep store ({type(exc).__name__})") from None


def missing(sweep: Sweep, folder: Path) -> np.ndarray:
    """Flat indices of the runs not yet stored."""
    done = np.asarray(_open(folder / STORE)["done"][...])
    return np.flatnonzero(~done.reshape(-1))


class Writer:
    """Writes finished runs into the store: the values first, the ``done`` flags last."""

    def __init__(self, sweep: Sweep, folder: Path):
        self.sweep = sweep
        self.group = _open(folder / STORE, "r+")

    def write(self, results: list[tuple[int, dict, str]]) -> None:
        if not results:
            return
        idx = np.array([np.unravel_index(flat, self.sweep.shape) for flat, _, _ in results]).T
        sel = tuple(idx)
        for m in ("status", *self.sweep.metrics):
            per_axis = m != "status" and METRICS[m][1]
            default = False if m == "converged" else (-1 if m == "status" else math.nan)
            vals = np.asarray([r.get(m, [default] * 3 if per_axis else default) for _, r, _ in results])
            if per_axis:  # one coordinate per (run, axis)
                at = (*(np.repeat(a, 3) for a in sel), np.tile(np.arange(3), len(results)))
                self.group[m].vindex[at] = vals.reshape(-1)
            else:
                self.group[m].vindex[sel] = vals
        self.group["done"].vindex[sel] = np.ones(len(results), dtype=bool)


def load(folder: str | Path):
    """The sweep's dataset (in memory) from ``folder`` (the ``--out`` of ``afmgen sweep``)."""
    import xarray as xr  # noqa: PLC0415

    path = Path(folder) / STORE
    if not path.is_dir():
        raise InputError(f"{str(folder)!r}: no sweep store ({STORE}) in this folder")
    consolidated = (path / ".zmetadata").is_file()  # a store of an older afmgen has none
    ds = xr.open_zarr(str(path), consolidated=consolidated, zarr_format=2, chunks=None).load()
    order = ["done", "status", *(m for m in METRICS if m in ds.data_vars)]
    return ds[order + [v for v in ds.data_vars if v not in order]]


def _fmt(v) -> str:
    return repr(float(v)) if isinstance(v, (float, np.floating)) else str(v)


def csv_text(ds) -> str:
    """One row per run: scenario, parameter values, status, and each metric (per-axis ones
    as three columns), with units in the headers."""
    params = [d for d in ds["status"].dims if d not in ("scenario", "run")]
    params += [n for n in ds.coords if n not in ("scenario", "run", "axis") and n not in params]
    metrics = [m for m in METRICS if m in ds.data_vars]
    head = ["scenario", *(["run"] if "run" in ds.dims else []),
            *(f"{n} [{ds[n].attrs.get('units', '')}]" for n in params), "status"]
    for m in metrics:
        unit = ds[m].attrs.get("units", "")
        head += [f"{m}_{a} [{unit}]" for a in AXES] if "axis" in ds[m].dims else [f"{m} [{unit}]"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    grid_dims = [d for d in ds["status"].dims]
    status = ds["status"].values
    scenarios = ds["scenario"].values
    coords = {n: (grid_dims.index(ds[n].dims[0]), ds[n].values) for n in params}
    values = {m: (ds[m].values, "axis" in ds[m].dims) for m in metrics}
    for idx in np.ndindex(status.shape):
        row = [str(scenarios[idx[0]])]
        if "run" in ds.dims:
            row.append(str(idx[1]))
        for n in params:
            d, vals = coords[n]
            row.append(_fmt(vals[idx[d]]))
        row.append(STATUS_NAMES.get(int(status[idx]), str(int(status[idx]))))
        for m in metrics:
            arr, per_axis = values[m]
            v = arr[idx]
            row += [_fmt(x) for x in v] if per_axis else [_fmt(v) if v.dtype != bool else str(bool(v))]
        w.writerow(row)
    return buf.getvalue()


def write_csv(folder: Path) -> Path:
    """``DIR/sweep.csv`` from the store, atomically (runs not yet done say ``not-run``)."""
    text = csv_text(load(folder))
    path = folder / CSV
    write_atomic(path, lambda f: f.write(text.encode()))
    return path
