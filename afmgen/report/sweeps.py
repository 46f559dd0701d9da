"""The report's robustness studies, run by ``afmgen.sweep`` (the report's "Robustness" section).

* Hamaker robustness: A_H and R_H each scaled 0.25-4x over a grid, every scenario of the
  model file, 1 ms from Table 3.2 (zero reference); ``--quick``: 3 x 3 points, nonlinear
  and combined-hgo, and 20 Monte Carlo draws.
* Monte Carlo: every plant parameter of (2.1)-(2.4) drawn normal with a 10 % standard
  deviation around its model value (seeded), the nonlinear controller, 1 ms.

Each study is a sweep file written here (``out/sweeps/<study>/sweep.toml``) and run into
its own store, so ``afmgen plot out/sweeps/<study>`` redraws it and its CSV is beside it.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np

from afmgen.modelfile.types import ModelFile
from afmgen.sweep import load, parse_sweep, run_sweep
from afmgen.sweep.plot import figures

PLANT_KEYS = ("m_t", "m_p", "k_t_star", "k_p", "c_t", "c_p", "T", "r_t", "A_H", "R_H", "epsilon")
HAMAKER_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)
HAMAKER_SCALES_QUICK = (0.25, 1.0, 4.0)
MC_RUNS, MC_RUNS_QUICK, MC_SEED, MC_STD = 1000, 20, 2026, 0.10
QUICK_SCENARIOS = ("nonlinear", "combined-hgo")  # --quick: one law that uses (2.4), one that estimates the force
T_END = 1e-3  # s, each run


def hamaker_text(model: ModelFile, scales, quick: bool = False) -> str:
    vals = ", ".join(f"{s:g}" for s in scales)
    names = [s for s in model.scenarios if not quick or s in QUICK_SCENARIOS] or list(model.scenarios)
    return (f"# Hamaker robustness: A_H and R_H scaled over a grid\n"
            f"scenarios = [{', '.join(repr(s) for s in names)}]\n"
            f"[run]\nreference = \"zero\"\nt_end = {T_END:g}\n"
            f"[parameters.A_H]\nkey = \"plant.A_H\"\nrelative = true\nvalues = [{vals}]\n"
            f"[parameters.R_H]\nkey = \"plant.R_H\"\nrelative = true\nvalues = [{vals}]\n")


def monte_carlo_text(runs: int) -> str:
    lines = ["# Monte Carlo: every plant parameter normal around its model value, 10 % standard deviation",
             'scenarios = ["nonlinear"]', "[run]", 'reference = "zero"', f"t_end = {T_END:g}",
             "[monte_carlo]", f"samples = {runs}", f"seed = {MC_SEED}"]
    for k in PLANT_KEYS:
        lines += [f"[parameters.{k}]", f'key = "plant.{k}"', "relative = true",
                  f'distribution = {{ kind = "normal", mean = 1.0, std = {MC_STD:g} }}']
    return "\n".join(lines) + "\n"


def _run(model: ModelFile, text: str, name: str, folder: Path):
    if folder.exists():
        shutil.rmtree(folder)  # the report's own output of an earlier report
    sweep = parse_sweep(text, f"{name}.toml", model=model)
    outcome = run_sweep(sweep, folder, progress=sys.stderr.isatty())
    ds = load(folder)
    return sweep, ds, outcome, figures(ds, folder)


def _tolerated(ok: np.ndarray, scales) -> str:
    """The range of scales around 1 over which every run converged (1-D boolean)."""
    i0 = list(scales).index(1.0)
    if not ok[i0]:
        return "none (fails at the model value)"
    lo = hi = i0
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi < len(ok) - 1 and ok[hi + 1]:
        hi += 1
    return f"{scales[lo]:g}–{scales[hi]:g}×"


def robustness_section(model: ModelFile, out: Path, quick: bool = False) -> str:
    """Run both studies into ``out/sweeps/`` and return the report's Markdown section."""
    scales = HAMAKER_SCALES_QUICK if quick else HAMAKER_SCALES
    base = out / "sweeps"
    _, ham, ham_out, ham_figs = _run(model, hamaker_text(model, scales, quick), "hamaker", base / "hamaker")
    runs = MC_RUNS_QUICK if quick else MC_RUNS
    mc_sweep, mc, mc_out, mc_figs = _run(model, monte_carlo_text(runs), "monte-carlo", base / "monte-carlo")
    conv = ham["converged"].values  # (scenario, A_H, R_H)
    i1 = list(scales).index(1.0)
    L = ["", "## Robustness", "",
         f"Sweeps with `afmgen sweep` (docs/sweep.md), each run {T_END * 1e3:g} ms from Table 3.2, zero reference. "
         "A run converges when no fault stops it and every axis' |e_1| ends within 2 % of its start (at least of "
         "1 nm). The controller is designed for each variant (the model file's values change for the design and "
         "the plant alike), so these are the surfaces each design tolerates; a plant that differs from the "
         "controller's own model is not part of this loop.", "",
         f"### Hamaker constants (A_H, R_H each {scales[0]:g}–{scales[-1]:g}× the model value)", "",
         f"{ham.sizes['scenario'] * len(scales) ** 2} runs in {ham_out.wall_s:.0f} s.", "",
         "| scenario | converged runs | A_H tolerated (R_H at 1×) | R_H tolerated (A_H at 1×) | failing (A_H×, R_H×): status |",
         "|---|---|---|---|---|"]
    status = ham["status"].values
    names = {int(v): n for v, n in zip(ham["status"].attrs["flag_values"], ham["status"].attrs["flag_meanings"].split())}
    for i, sc in enumerate(ham["scenario"].values):
        bad = [f"({scales[a]:g}, {scales[r]:g}): {names[int(status[i, a, r])] if status[i, a, r] else 'not converged'}"
               for a in range(len(scales)) for r in range(len(scales)) if not conv[i, a, r]]
        L.append(f"| {sc} | {int(conv[i].sum())}/{conv[i].size} | {_tolerated(conv[i, :, i1], scales)} | "
                 f"{_tolerated(conv[i, i1, :], scales)} | {'; '.join(bad) or 'none'} |")
    obs = [i for i, sc in enumerate(ham["scenario"].values) if model.scenarios[str(sc)].observer]
    sf = [i for i, sc in enumerate(ham["scenario"].values) if not model.scenarios[str(sc)].observer]
    if obs and sf:
        o, s = int(conv[obs].sum()), int(conv[sf].sum())
        L += ["", f"The loops that estimate the force (observers) converged on {o} of {conv[obs].size} points; the "
                  f"laws that use (2.4) on {s} of {conv[sf].size}."]
    L += [""] + [f"![Hamaker robustness]({f.relative_to(out)})" for f in ham_figs]
    mconv = mc["converged"].values[0]
    L += ["", f"### Monte Carlo: every plant parameter ±{MC_STD * 100:g} % (normal, seed {MC_SEED})", "",
          f"{runs} draws of {', '.join(PLANT_KEYS)} (each a factor on its model value), nonlinear controller, "
          f"{mc_out.wall_s:.0f} s (one design and build per draw).", "",
          f"Converged: {int(mconv.sum())} of {runs}."]
    st = mc["settling_time"].values[0].max(axis=-1)
    fin = st[np.isfinite(st)]
    if len(fin):
        L.append(f"Settling time (slowest axis) of the converged runs: median {np.median(fin) * 1e6:.0f} µs, "
                 f"95th percentile {np.percentile(fin, 95) * 1e6:.0f} µs, max {fin.max() * 1e6:.0f} µs.")
    if (~mconv).any():
        rows = []
        for p in mc_sweep.parameters:
            v = mc[p.name].values
            rows.append(f"{p.name} {v[~mconv].min():.3g}–{v[~mconv].max():.3g}")
        L.append(f"Factors of the {int((~mconv).sum())} runs that did not converge: " + "; ".join(rows) + ".")
    tol = [f"{p.name} {mc[p.name].values[mconv].min():.3g}–{mc[p.name].values[mconv].max():.3g}"
           for p in mc_sweep.parameters] if mconv.any() else []
    if tol:
        L.append("Factors covered by converged runs: " + "; ".join(tol) + ".")
    L += [""] + [f"![Monte Carlo]({f.relative_to(out)})" for f in mc_figs]
    return "\n".join(L) + "\n"
