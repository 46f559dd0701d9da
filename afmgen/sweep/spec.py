"""Sweep stage, the sweep file: TOML -> a validated, frozen :class:`Sweep` (docs/sweep.md).

A sweep runs the same closed loop for every point of a grid (the product of the listed
parameter values) or of a Monte Carlo sample (``[monte_carlo]``: every parameter drawn
from its distribution with a seed), for each of the listed scenarios. Every parameter is
a model-file key (``plant.A_H``, ``initial.x_t.z``, ``observer.combined.eps_h``, ...),
optionally one axis of a per-axis key, optionally relative (the values multiply the
model file's value). Every value of every point is validated against the model file's
schema here, before anything runs or is written; a bad file is an InputError of one
line naming the key.
"""

from __future__ import annotations

import hashlib
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from afmgen.errors import InputError
from afmgen.modelfile.facts import INTEGRATOR
from afmgen.modelfile.schema import INTEGRATORS, load_model, schema_key, with_changes
from afmgen.modelfile.types import ModelFile

AXES = ("x", "y", "z")
REFERENCES = ("zero", "raster")
NUMERIC_KINDS = ("pos", "pos_inf", "nonneg", "real", "unit_open", "fraction", "gt1")
RESERVED_DIMS = ("scenario", "run", "axis")
SPACINGS = ("linear", "log")
DISTRIBUTIONS = {"uniform": ("low", "high"), "log-uniform": ("low", "high"), "normal": ("mean", "std")}
ROWS_PER_RUN = 1000  # default recording: about this many rows per run (settling time and J_c read them)
# Metrics of a run: name -> (unit, per axis, meaning). ``status`` and ``done`` are always stored.
METRICS = {
    "converged": ("1", False, "no fault, and every axis' |e_1| ends within 2 % of its start (at least of 1 nm)"),
    "fault_time": ("s", False, "time of the fault (jump-to-contact, divergence, non-finite state); NaN if none"),
    "settling_time": ("s", True, "2 % settling time of e_1 on the recorded rows; inf if it never settles"),
    "peak_abs_e1": ("m", True, "peak |e_1| over every step (up to the fault for a faulted run)"),
    "final_abs_e1": ("m", True, "|e_1| at the end of a completed run"),
    "peak_abs_u": ("V", True, "peak |u| (the command) over every step"),
    "saturated_fraction": ("1", True, "fraction of the steps at the output-feedback saturation bound (5.10)/(5.13)"),
    "amplifier_saturated_fraction": ("1", True, "fraction of the steps whose command was beyond the amplifier's range"),
    "J_c": ("1", False, "composite cost (4.19) along the run (weights of Table 4.1), on the recorded rows"),
}
RUN_KEYS = ("reference", "t_end", "dt", "integrator", "record_every")
TOP_KEYS = ("model", "scenarios", "metrics", "run", "monte_carlo", "parameters")
PARAMETER_KEYS = ("key", "relative", "values", "range", "distribution")


@dataclass(frozen=True)
class Parameter:
    """One swept model-file key. ``path`` is the key's path in the model file, ``axis``
    the index of the one axis it sets (None: the whole value), ``relative`` whether the
    values are factors of the model file's value. ``values`` holds the grid's values, or
    the Monte Carlo draws (one per run)."""

    name: str  # the dataset's dimension (grid) or coordinate (Monte Carlo)
    key: str  # as written in the sweep file, e.g. "plant.k_t_star.z"
    path: tuple[str, ...]
    axis: int | None
    relative: bool
    unit: str  # of the values: the key's unit, or "1" when relative
    key_unit: str  # the model-file key's unit
    base: Any  # the model file's value (a float, or a 3-tuple for a per-axis key)
    values: tuple[float, ...]
    source: str  # "values", "range" or "distribution", with its parameters in words

    @property
    def runtime(self) -> bool:
        """True for the initial state: passed to the C loop as x0, no rebuild."""
        return self.path[0] == "initial"

    def model_value(self, v: float):
        """The model-file value this parameter value stands for."""
        if self.axis is None:
            if isinstance(self.base, tuple):
                return [b * v for b in self.base] if self.relative else [v, v, v]
            return self.base * v if self.relative else v
        out = list(self.base)
        out[self.axis] = out[self.axis] * v if self.relative else v
        return out


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: the base model, the scenarios, the parameters, the run settings."""

    name: str  # file name of the sweep file
    text: str  # the sweep file as written (kept in the dataset's attributes)
    sha256: str  # of the text and of the model file: what a resumed sweep must match
    model: ModelFile
    scenarios: tuple[str, ...]
    parameters: tuple[Parameter, ...]
    kind: str  # "grid" or "monte-carlo"
    samples: int  # Monte Carlo draws (0 for a grid)
    seed: int | None
    metrics: tuple[str, ...]
    reference: str
    t_end: float
    dt: float | None
    integrator: str | None
    record_every: int | None

    @property
    def shape(self) -> tuple[int, ...]:
        """(scenarios, then one length per parameter) for a grid, (scenarios, samples) for a Monte Carlo."""
        if self.kind == "grid":
            return (len(self.scenarios), *(len(p.values) for p in self.parameters))
        return (len(self.scenarios), self.samples)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def point(self, flat: int) -> tuple[str, dict[str, float], tuple[int, ...]]:
        """(scenario, {parameter name: value}, index in the dataset) of the run ``flat``."""
        idx = tuple(int(i) for i in np.unravel_index(flat, self.shape))
        if self.kind == "grid":
            vals = {p.name: p.values[i] for p, i in zip(self.parameters, idx[1:])}
        else:
            vals = {p.name: p.values[idx[1]] for p in self.parameters}
        return self.scenarios[idx[0]], vals, idx

    def changes(self, values: dict[str, float]) -> tuple[dict, dict]:
        """(changes that need their own build, changes of the initial state) of a point,
        as ``with_changes`` takes them: {path: value}. Two axes of one per-axis key are
        merged into one value."""
        build, initial = {}, {}
        for p in self.parameters:
            target = initial if p.runtime else build
            v = p.model_value(values[p.name])
            if p.axis is not None and p.path in target:
                merged = list(target[p.path])
                merged[p.axis] = v[p.axis]
                v = merged
            target[p.path] = tuple(v) if isinstance(v, list) else v
        return build, initial

    def run_steps(self, scenario: str) -> int:
        """Steps of one run of ``scenario``."""
        dt = self.dt if self.dt is not None else self.model.scenario(scenario).options.dt
        return max(1, int(round(self.t_end / dt)))

    def record_every_for(self, scenario: str) -> int:
        """The recording period of ``scenario``'s runs: the file's, or about ROWS_PER_RUN rows."""
        if self.record_every is not None:
            return self.record_every
        return max(1, self.run_steps(scenario) // ROWS_PER_RUN)


def variant_label(build: dict) -> str:
    """The label of a build variant (part of its model name, so of its description): the
    same changes give the same label, and so the same library, wherever it is built."""
    return "sweep: " + ", ".join(f"{'.'.join(k)}={v!r}" for k, v in sorted(build.items()))


def _err(where: str, what: str) -> InputError:
    return InputError(f"{where}: {what}")


def _number(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _err(where, f"must be a finite number, got {v!r}")
    return float(v)


def _check_keys(where: str, table: Any, allowed: tuple[str, ...]) -> dict:
    if not isinstance(table, dict):
        raise _err(where, f"must be a table, got {type(table).__name__}")
    for k in table:
        if k not in allowed:
            raise _err(f"{where}.{k}" if where else k, f"unknown key (allowed: {', '.join(allowed)})")
    return table


def _resolve_key(where: str, key: Any, model: ModelFile) -> tuple[tuple[str, ...], int | None, Any, Any]:
    """(path, axis, the model file's value, schema entry) of a sweep key such as "plant.A_H" or "initial.x_t.z"."""
    if not isinstance(key, str) or not key:
        raise _err(where, f"must be a model-file key such as 'plant.A_H', got {key!r}")
    parts = tuple(key.split("."))
    axis = None
    entry = schema_key(parts)
    if entry is None and len(parts) > 1 and parts[-1] in AXES:
        entry = schema_key(parts[:-1])
        if entry is not None:
            if not entry.per_axis:
                raise _err(where, f"{'.'.join(parts[:-1])} has one value, not one per axis: leave out .{parts[-1]}")
            axis, parts = AXES.index(parts[-1]), parts[:-1]
    if entry is None:
        raise _err(where, f"unknown model-file key {key!r} (see models/thesis.toml for every key)")
    if entry.kind not in NUMERIC_KINDS:
        raise _err(where, f"{key!r} is not a number and cannot be swept")
    if parts[0] == "simulation" and parts[1] in RUN_KEYS:
        raise _err(where, f"{key!r} is a setting of every run: give it in [run], not as a parameter")
    node: Any = model.parameters()
    for i, part in enumerate(parts):
        if not isinstance(node, dict) or part not in node:
            raise _err(where, f"[{'.'.join(parts[:i + 1])}] is missing from {model.name}")
        node = node[part]
    if node is None:
        raise _err(where, f"{key!r} is not set in {model.name} (an optional key: set it there to sweep it)")
    return parts, axis, (tuple(node) if isinstance(node, (list, tuple)) else node), entry


def _grid_values(where: str, p: dict) -> tuple[tuple[float, ...], str]:
    if "values" in p:
        vals = p["values"]
        if not isinstance(vals, list):
            raise _err(f"{where}.values", f"must be a list of numbers, got {vals!r}")
        if not vals:
            raise _err(f"{where}.values", "is empty: give at least one value")
        out = tuple(_number(f"{where}.values[{i}]", v) for i, v in enumerate(vals))
        return out, f"values {list(out)}"
    r = _check_keys(f"{where}.range", p["range"], ("start", "stop", "num", "step", "spacing"))
    for k in ("start", "stop"):
        if k not in r:
            raise _err(f"{where}.range.{k}", "is required")
    start, stop = _number(f"{where}.range.start", r["start"]), _number(f"{where}.range.stop", r["stop"])
    if ("num" in r) == ("step" in r):
        raise _err(f"{where}.range", "give exactly one of num (number of values) and step")
    spacing = r.get("spacing", "linear")
    if spacing not in SPACINGS:
        raise _err(f"{where}.range.spacing", f"must be one of {', '.join(SPACINGS)}, got {spacing!r}")
    if "num" in r:
        num = r["num"]
        if isinstance(num, bool) or not isinstance(num, int):
            raise _err(f"{where}.range.num", f"must be an integer, got {num!r}")
        if num < 1:
            raise _err(f"{where}.range.num", f"is {num}: the range is empty (give num >= 1)")
        if spacing == "log":
            if start <= 0 or stop <= 0:
                raise _err(f"{where}.range", f"a log spacing needs start and stop > 0, got {start:g}, {stop:g}")
            vals = np.geomspace(start, stop, num) if num > 1 else np.array([start])
        else:
            vals = np.linspace(start, stop, num)
        return tuple(float(v) for v in vals), f"range {start:g} .. {stop:g}, {num} values ({spacing})"
    if spacing != "linear":
        raise _err(f"{where}.range.spacing", "a range with step is linear; use num for a log spacing")
    step = _number(f"{where}.range.step", r["step"])
    if step == 0 or (stop - start) / step < 0:
        raise _err(f"{where}.range", f"is empty: from {start:g} to {stop:g} in steps of {step:g}")
    n = int(math.floor((stop - start) / step * (1 + 1e-12))) + 1
    if n > 1_000_000:
        raise _err(f"{where}.range", f"has {n} values; at most 1000000")
    return tuple(float(start + i * step) for i in range(n)), f"range {start:g} .. {stop:g} step {step:g}"


def _distribution(where: str, d: Any) -> tuple[str, float, float]:
    d = _check_keys(where, d, ("kind", "low", "high", "mean", "std"))
    kind = d.get("kind")
    if kind not in DISTRIBUTIONS:
        raise _err(f"{where}.kind", f"must be one of {', '.join(DISTRIBUTIONS)}, got {kind!r}")
    a_name, b_name = DISTRIBUTIONS[kind]
    for k in d:
        if k not in ("kind", a_name, b_name):
            raise _err(f"{where}.{k}", f"does not apply to a {kind} distribution (it takes {a_name}, {b_name})")
    for k in (a_name, b_name):
        if k not in d:
            raise _err(f"{where}.{k}", f"is required for a {kind} distribution")
    a, b = _number(f"{where}.{a_name}", d[a_name]), _number(f"{where}.{b_name}", d[b_name])
    if kind == "normal" and not b > 0:
        raise _err(f"{where}.std", f"must be > 0, got {b:g}")
    if kind != "normal" and not b > a:
        raise _err(f"{where}.high", f"must be > low ({a:g}), got {b:g}")
    if kind == "log-uniform" and not a > 0:
        raise _err(f"{where}.low", f"must be > 0 for a log-uniform distribution, got {a:g}")
    return kind, a, b


def _draw(kind: str, a: float, b: float, n: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "uniform":
        return rng.uniform(a, b, n)
    if kind == "log-uniform":
        return np.exp(rng.uniform(np.log(a), np.log(b), n))
    return rng.normal(a, b, n)


def parse_sweep(text: str, name: str = "<string>", folder: Path | None = None, model: ModelFile | None = None) -> Sweep:
    """Validate a sweep file's text. ``folder`` resolves a relative ``model`` path (the
    sweep file's folder); ``model`` overrides the file's model (tests, the report)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{name}: not valid TOML ({exc})") from None
    _check_keys("", data, TOP_KEYS)
    try:
        return _parse(data, text, name, folder, model)
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None


def _model_of(data: dict, folder: Path | None) -> ModelFile:
    """The model file named by ``data["model"]`` (relative to ``folder``), or the default one."""
    if "model" not in data:
        return load_model()
    mp = data["model"]
    if not isinstance(mp, str) or not mp:
        raise _err("model", f"must be the path of a model file, got {mp!r}")
    path = Path(mp)
    if not path.is_absolute() and folder is not None:
        path = folder / path
    return load_model(path)


def _scenarios(data: dict, model: ModelFile) -> list[str]:
    """The scenarios listed (default: all of the model's), each once and each the model's."""
    scen = data.get("scenarios", list(model.scenarios))
    if not isinstance(scen, list) or not scen or not all(isinstance(s, str) for s in scen):
        raise _err("scenarios", f"must be a non-empty list of scenario names, got {scen!r}")
    for s in scen:
        if s not in model.scenarios:
            raise _err("scenarios", f"{s!r} is not a scenario of {model.name} (one of {', '.join(model.scenarios)})")
    if len(set(scen)) != len(scen):
        raise _err("scenarios", "lists a scenario twice")
    return scen


def _metrics(data: dict) -> list[str]:
    """The metrics listed (default: all of ``METRICS``), each a known one."""
    metrics = data.get("metrics", list(METRICS))
    if not isinstance(metrics, list) or not metrics:
        raise _err("metrics", f"must be a non-empty list of metric names, got {metrics!r}")
    for m in metrics:
        if m not in METRICS:
            raise _err("metrics", f"unknown metric {m!r} (one of {', '.join(METRICS)})")
    return metrics


def _run_table(data: dict, scen: list[str], model: ModelFile) -> tuple[str, float, float | None, str | None, int | None]:
    """The checked ``[run]`` table: reference, t_end, dt, integrator and record_every."""
    run = _check_keys("run", data.get("run", {}), RUN_KEYS)
    reference = run.get("reference", "zero")
    if reference not in REFERENCES:
        raise _err("run.reference", f"must be one of {', '.join(REFERENCES)}, got {reference!r}")
    if "t_end" not in run:
        raise _err("run.t_end", "is required (simulated time of each run [s])")
    t_end = _number("run.t_end", run["t_end"])
    if t_end <= 0:
        raise _err("run.t_end", f"must be > 0 s, got {t_end:g}")
    dt = None
    if "dt" in run:
        dt = _number("run.dt", run["dt"])
        if not 0 < dt <= t_end:
            raise _err("run.dt", f"must be in (0, t_end] s, got {dt:g}")
    integrator = run.get("integrator")
    if integrator is not None and integrator not in INTEGRATORS:
        raise _err("run.integrator", f"must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    observed = [s for s in scen if model.scenarios[s].observer is not None]
    if integrator is not None and observed and not INTEGRATOR[integrator].observers:
        raise _err("run.integrator", f"{integrator} is for state-feedback loops; {', '.join(observed)} has an "
                                     f"observer (use etd3)")
    rec = run.get("record_every")
    if rec is not None and (isinstance(rec, bool) or not isinstance(rec, int) or rec < 1):
        raise _err("run.record_every", f"must be an integer >= 1, got {rec!r}")
    return reference, t_end, dt, integrator, rec


def _monte_carlo(data: dict) -> tuple[dict | None, int, int | None]:
    """The checked ``[monte_carlo]`` table (None without one), its samples (0 without) and seed."""
    mc = data.get("monte_carlo")
    samples, seed = 0, None
    if mc is not None:
        mc = _check_keys("monte_carlo", mc, ("samples", "seed"))
        samples, seed = mc.get("samples"), mc.get("seed")
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise _err("monte_carlo.samples", f"must be an integer >= 1, got {samples!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise _err("monte_carlo.seed", f"must be an integer >= 0 (the draws are reproducible), got {seed!r}")
    return mc, samples, seed


def _parameter(pname: str, p: Any, ss, model: ModelFile, mc: dict | None, samples: int, targets: dict) -> Parameter:
    """The parameter ``[parameters.<pname>]``: its target (recorded in ``targets``) and values (drawn from ``ss``)."""
    where = f"parameters.{pname}"
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_.\-]*", pname):
        raise _err(where, "a parameter's name must start with a letter and hold letters, digits, _ . - only")
    if pname in RESERVED_DIMS:
        raise _err(where, f"conflicting dimensions: {pname!r} is the dataset's own dimension; choose another name")
    p = _check_keys(where, p, PARAMETER_KEYS)
    key = p.get("key", pname)
    path, axis, base, entry = _resolve_key(f"{where}.key" if "key" in p else where, key, model)
    for other, (opath, oaxis) in targets.items():
        if opath == path and (axis is None or oaxis is None or axis == oaxis):
            raise _err(where, f"conflicting dimensions: sets {key!r}, which parameters.{other} sets too")
    targets[pname] = (path, axis)
    relative = p.get("relative", False)
    if not isinstance(relative, bool):
        raise _err(f"{where}.relative", f"must be true or false, got {relative!r}")
    given = [k for k in ("values", "range", "distribution") if k in p]
    if len(given) != 1:
        raise _err(where, "give exactly one of values (a list), range, distribution")
    if given[0] == "distribution":
        if mc is None:
            raise _err(f"{where}.distribution", "needs a [monte_carlo] table (samples, seed)")
        dk, a, b = _distribution(f"{where}.distribution", p["distribution"])
        values = tuple(float(v) for v in _draw(dk, a, b, samples, np.random.default_rng(ss)))
        source = f"{dk} ({DISTRIBUTIONS[dk][0]} {a:g}, {DISTRIBUTIONS[dk][1]} {b:g})"
    else:
        if mc is not None:
            raise _err(where, f"conflicting dimensions: a Monte Carlo draws every parameter from a distribution, "
                              f"but this one has {given[0]} (a grid dimension)")
        values, source = _grid_values(where, p)
    return Parameter(pname, key, path, axis, relative, "1" if relative else entry.unit, entry.unit, base, values, source)


def _parse(data: dict, text: str, name: str, folder: Path | None, model: ModelFile | None) -> Sweep:
    """The sweep of the sweep file ``data`` (parsed from ``text``), every table checked."""
    if model is None:
        model = _model_of(data, folder)
    scen = _scenarios(data, model)
    metrics = _metrics(data)
    reference, t_end, dt, integrator, rec = _run_table(data, scen, model)
    mc, samples, seed = _monte_carlo(data)
    params_in = data.get("parameters", {})
    if not isinstance(params_in, dict) or not params_in:
        raise _err("parameters", "must be a table of at least one parameter, e.g. [parameters.A_H]")
    kind = "monte-carlo" if mc is not None else "grid"
    seeds = np.random.SeedSequence(seed).spawn(len(params_in)) if mc is not None else [None] * len(params_in)
    targets = {}
    params = [_parameter(pname, p, ss, model, mc, samples, targets) for (pname, p), ss in zip(params_in.items(), seeds)]
    sweep = Sweep(name, text, hashlib.sha256((text + "\0" + model.sha256).encode()).hexdigest(), model, tuple(scen),
                  tuple(params), kind, samples, seed, tuple(metrics), reference, t_end, dt, integrator, rec)
    _check_points(sweep)
    return sweep


def _check_points(sweep: Sweep) -> None:
    """Every point through the model file's schema (``with_changes``), once per distinct
    combination of values; a rejected point is narrowed down to the parameter whose
    value the schema rejects (the error names it and, for a Monte Carlo, the draw)."""
    seen: set = set()
    for flat in range(sweep.size // len(sweep.scenarios)):
        _, vals, idx = sweep.point(flat)
        build, initial = sweep.changes(vals)
        key = repr(sorted(build.items())) + repr(sorted(initial.items()))
        if key in seen:
            continue
        seen.add(key)
        try:
            with_changes(sweep.model, {**build, **initial}, "check")
        except InputError as exc:
            at = f" (draw {idx[1]})" if sweep.kind == "monte-carlo" else ""
            for p in sweep.parameters:
                try:
                    with_changes(sweep.model, {p.path: p.model_value(vals[p.name])}, "check")
                except InputError as single:
                    raise _err(f"parameters.{p.name}", f"value {vals[p.name]:g}{at}: {single}") from None
            raise _err("parameters", f"the point {vals}{at}: {exc}") from None


def load_sweep(path: str | Path, model: ModelFile | None = None) -> Sweep:
    """Read and validate a sweep file (InputError, one line naming the key, otherwise)."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise InputError(f"{p.name}: cannot read sweep file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise InputError(f"{p.name}: not a UTF-8 text file") from None
    return parse_sweep(text, p.name, p.parent, model)
