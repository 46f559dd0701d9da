"""`afmgen report`: figures, sweeps and the thesis' claims checked, as out/report.md.

Runs every scenario (raster reference, as the thesis' figures; and zero reference for the
settling times), the epsilon sweeps, the controller comparison and the region of
attraction, draws the figures (afmgen.figures) and writes a Markdown report with the
figures inlined, the parameter set, the generated-code hashes and the deviations from
the thesis.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from . import analysis as A
from . import figures as F
from .config import ModelFile
from .model import axes_from_model, initial_state

DEVIATIONS = [
    "Table 3.2 over-determines the state; x_p and v_p are derived from z_1, z_2 (docs/design.md).",
    "(3.4) M_1, M_2 are 12x6; the Table 3.3 weights enter the cost squared.",
    "(3.11) cross term is N_0'M_0 (printed N_0').",
    "(3.26) G_1: derived from u_s + u_f(z - z_s) with A_22s; the printed sign and A_22 are selectable (composite = \"printed\").",
    "(4.18) A_2^-1 replaced by A_2s^-1 as in (4.3)/(4.13); printed form selectable.",
    "(4.9)/(4.10) are a Lyapunov design, not the solution of (4.8); implemented as printed.",
    "PD (4.21) gains: not given; LQR of the mechanics' linearisation with the Table 4.1 cost.",
    "(5.10)/(5.13): the force is M_t sigma^ (printed sigma_Fts sigma); (5.9): z^_2 = eps K_t(...) (printed K_t(...)).",
    "(5.12): tip innovation (M_p/K_t) sigma^_1 - x^_1t (printed sigma^_1 - M_p^-1 K_t x^_1t, an acceleration).",
    "Saturation bound: 1.2 x the state-feedback run's peak |u| (the thesis reads it off Fig. 4.9).",
    "Raster reference: afmgen's choice (5 nm triangle, 1 ms line, 1 nm steps); the thesis does not specify it.",
]


def _rel(path: Path, out: Path) -> str:
    return str(path.relative_to(out))


def build(model: ModelFile, out: Path, quick: bool = False) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    say = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    t_end = 1e-3 if quick else model.values["simulation"]["t_end"]

    say("report: scenarios (raster and zero reference) ...")
    runs = []
    for sc in model.scenarios:
        for ref in ("raster", "zero"):
            runs.append((sc, ref))
    results = {}
    for sc, ref in runs:
        results[(sc, ref)] = A.simulate(model, sc, reference=ref, t_end=t_end, record_every=100 if quick else 200)
    figure_groups = {sc: F.scenario_groups(model, results[(sc, "raster")], fig_dir) for sc in model.scenarios}

    say("report: epsilon sweep ...")
    sweep = A.epsilon_sweep(model, t_end=5e-4 if quick else 2e-3, epsilons=(0.1, 0.02) if quick else A.EPSILONS)
    eps_figs = [F.epsilon_figure(sweep, c, fig_dir) for c in ("linear", "nonlinear")]
    comp = {c: results[(c, "raster")] for c in ("linear", "nonlinear", "pd") if c in model.scenarios}
    comp_fig = F.comparison_figure(comp, fig_dir)

    say("report: region of attraction ...")
    if quick:
        roa = A.region_of_attraction(model, heights_nm=(-1.38, -1.35, -1.0, 3.0, 100.0), laterals_nm=(0.0, 300.0), t_end=5e-4)
    else:
        roa = A.region_of_attraction(
            model, heights_nm=(-1.38, -1.35, -1.32, -1.3, -1.2, -1.0, -0.5, 0.5, 1, 3, 10, 100, 1000),
            laterals_nm=(0.0, 30.0, 3000.0))
    roa_fig = F.roa_figure(roa, fig_dir, axes_from_model(model.values)[1].z_b * 1e9)

    text = _render(model, out, results, figure_groups, sweep, eps_figs, comp_fig, roa, roa_fig, t_end)
    path = out / "report.md"
    path.write_text(text)
    say(f"report: wrote {path}")
    return path


def _render(model, out, results, groups, sweep, eps_figs, comp_fig, roa, roa_fig, t_end) -> str:
    L = ["# afmgen: the thesis' results, reproduced", "",
         f"Model file `{model.name}` (sha256 `{model.sha256[:16]}…`), Table 3.2 start, horizon {t_end * 1e3:g} ms. "
         "All numbers below were measured by this run.", ""]
    # claims table
    L += ["## Claims checked", "", "| claim (thesis) | measured | verdict |", "|---|---|---|"]
    settle = {}
    for sc in model.scenarios:
        r = results[(sc, "zero")]
        settle[sc] = [A.settling_time(r.t, r.e1[:, i]) for i in range(3)]
    worst = max(max(v) for v in settle.values())
    L.append("| convergence \"within a few milliseconds\" (ch. 3-5) | 2 % settling times of e_1 per axis: "
             + "; ".join(f"{sc} " + "/".join(f"{s * 1e6:.0f}" for s in v) + " µs" for sc, v in settle.items())
             + f" | {'holds' if worst < 5e-3 else 'does not hold'}: slowest {worst * 1e6:.0f} µs |")
    b = roa["boundary"]
    lin_only, nl_only = b["linear_only_fails_nm"], b["nonlinear_only_fails_nm"]
    if lin_only and not nl_only:
        verdict = f"holds, near contact only: the linear controller fails at x_tz,0 = {lin_only} nm where the nonlinear one converges"
    elif not lin_only and not nl_only:
        verdict = "not reproduced: both controllers fail at the same initial conditions"
    else:
        verdict = f"mixed: only linear fails at {lin_only} nm, only nonlinear at {nl_only} nm"
    L.append("| \"when the initial conditions were raised … the system would go unstable with the linear controller\" (3.4) | "
             f"grid x_tz,0 ∈ {roa['heights_nm']} nm × x_tx,0 ∈ {roa['laterals_nm']} nm from Table 3.2: linear fails at "
             f"x_tz,0 = {b['linear']['failing_heights_nm']} nm, nonlinear at {b['nonlinear']['failing_heights_nm']} nm "
             f"(x_tz is measured from z_b = {axes_from_model(model.values)[1].z_b * 1e9:.4g} nm above the sample); "
             "every other start converges | {verdict} |".replace("{verdict}", verdict))
    rows = [r for r in sweep["table"] if r["controller"] == "nonlinear" and "J_c" in r]
    if rows:
        L.append("| near-optimality, J_c → V_s(e_0) as ε → 0 (Theorem 4.2.1) | "
                 + "; ".join(f"ε = {r['epsilon']:g}: J_c/V_s = {r['J_c'] / r['V_s']:.4f}" for r in rows)
                 + f" | {'ratio falls toward 1 as ε decreases' if rows[-1]['J_c'] / rows[-1]['V_s'] < rows[0]['J_c'] / rows[0]['V_s'] else 'ratio does not fall with ε'}"
                 + f" ({rows[0]['J_c'] / rows[0]['V_s']:.4g} → {rows[-1]['J_c'] / rows[-1]['V_s']:.4g})"
                 + ("" if abs(rows[-1]["J_c"] / rows[-1]["V_s"] - 1) < 0.05 else "; not within 5 % of 1 at the smallest ε") + " |")
    sf = results.get(("nonlinear", "raster"))
    for sc in ("combined-hgo", "cascaded-ehgo"):
        if sc in model.scenarios and sf is not None:
            d = A.trajectory_distance(results[(sc, "raster")], sf, t_min=20e-6)
            L.append(f"| output feedback recovers state feedback (ch. 5), {sc} | max abs(x_t^OF − x_t^SF) after 20 µs: "
                     + "/".join(f"{v * 1e9:.3g}" for v in d) + " nm (x/y/z); peak abs(x_t^SF) "
                     + f"{np.abs(sf.x_t).max() * 1e9:.3g} nm | {'recovers' if d.max() < 0.02 * np.abs(sf.x_t).max() else 'differs'} |")
    L.append("")
    # sweep table
    L += ["## Sweeps", "", "### ε comparison (Figs. 3.11, 4.11; z_1,0 = 0)", "",
          "| controller | ε | dt [s] | settling x/y/z [µs] | J_c | V_s(e_0) | note |", "|---|---|---|---|---|---|---|"]
    for r in sweep["table"]:
        st = "/".join(f"{s * 1e6:.0f}" for s in r.get("settling_s", [])) or "–"
        L.append(f"| {r['controller']} | {r['epsilon']:g} | {r['dt']:.2g} | {st} | "
                 f"{r.get('J_c', float('nan')):.4g} | {r.get('V_s', float('nan')):.4g} | {r['error'] or ''} |")
    L += ["", *[f"![{p.stem}]({_rel(p, out)})" for p in eps_figs], "", "### Controller comparison (Fig. 4.12)", "",
          f"![controller comparison]({_rel(comp_fig, out)})", "", "### Region of attraction", "",
          f"![region of attraction]({_rel(roa_fig, out)})", ""]
    for c in ("linear", "nonlinear"):
        L.append(f"- {c}: converges at every lateral offset for x_tz,0 ∈ {b[c]['converges_for_heights_nm']} nm; "
                 f"fails (jump-to-contact or divergence) for {b[c]['failing_heights_nm']} nm.")
    L.append("")
    # figures per scenario
    L += ["## Figures per scenario (raster reference)", ""]
    for sc, files in groups.items():
        meta = results[(sc, "raster")].meta
        L += [f"### {sc}", "", f"Controller {meta['controller']}, observer {meta['observer'] or 'none'}, "
              f"{meta['integrator']} dt = {meta['dt']:g} s, generated code sha256 `{meta['code_sha256'][:16]}…`.", ""]
        L += [f"![{p.stem}]({_rel(p, out)})" for p in files] + [""]
    # parameters, hashes, deviations
    p = model.values["plant"]
    axes, tip = axes_from_model(model.values)
    L += ["## Parameter set", "", "| symbol | value | unit |", "|---|---|---|"]
    for k, unit in (("m_t", "kg"), ("m_p", "kg"), ("k_t_star", "N/m"), ("k_p", "N/m"), ("c_t", "N s/m"), ("c_p", "N s/m"),
                    ("T", "N/V"), ("r_t", "m"), ("A_H", "J"), ("R_H", "J m^6"), ("epsilon", "1")):
        v = p[k]
        L.append(f"| {k} | {v[0] if isinstance(v, tuple) else v:g} | {unit} |")
    L += [f"| K_t = K_t*/ε² | {axes[0].k_t:g} | N/m |", f"| z_b | {tip.z_b:.5g} | m |",
          f"| initial state (x_t, v_t, x_p, v_p) | {', '.join(f'{x:.3g}' for x in initial_state(model.values)[[0, 3, 6, 9]])} | SI |", ""]
    L += ["## Generated-code hashes", "", "| scenario | code sha256 |", "|---|---|"]
    for sc in model.scenarios:
        L.append(f"| {sc} | `{results[(sc, 'raster')].meta['code_sha256']}` |")
    L += ["", "## Deviations from the printed thesis", "", *[f"- {d}" for d in DEVIATIONS],
          "", "Details: docs/design.md, docs/observers.md.", ""]
    return "\n".join(L)
