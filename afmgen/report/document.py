"""`afmgen report`: figures, sweeps and the thesis' claims checked, as out/report.md.

Runs every scenario (raster reference, as the thesis' figures; and zero reference for the
settling times), the epsilon sweeps, the controller comparison and the region of
attraction, draws the figures (afmgen.report.figures) and writes a Markdown report with the
figures inlined, the parameter set, the generated-code hashes and the deviations from
the thesis.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from afmgen.errors import InputError
from afmgen.report import analysis as A
from afmgen.report import figures as F
from afmgen.modelfile.types import ModelFile
from afmgen.physics.model import axes_from_model, initial_state
from afmgen.report.imaging import section as imaging_section
from afmgen.report.summary import line_tracking
from afmgen.report.sweeps import robustness_section

def deviations(model: ModelFile) -> list[str]:
    """The deviations from the printed thesis, with this model's numbers."""
    sec, ras = model.output_feedback, model.raster
    return BASE_DEVIATIONS + [
        f"Saturation bound: {sec.saturation_margin:g} x the peak |u| of the state-feedback scenario "
        f"'{sec.saturation_source}' (the thesis reads it off Fig. 4.9).",
        f"Raster reference: afmgen's choice ({ras.amplitude_x * 1e9:g} nm triangle, {ras.line_period * 1e3:g} ms line, "
        f"{ras.line_step_y * 1e9:g} nm steps); the thesis does not specify it.",
    ]


BASE_DEVIATIONS = [
    "Table 3.2 over-determines the state; x_p and v_p are derived from z_1, z_2 (docs/design.md).",
    "(3.4) M_1, M_2 are 12x6; the Table 3.3 weights enter the cost squared.",
    "(3.11) cross term is N_0'M_0 (printed N_0').",
    "(3.26) G_1: derived from u_s + u_f(z - z_s) with A_22s; the printed sign and A_22 are selectable (composite = \"printed\").",
    "(4.18) A_2^-1 replaced by A_2s^-1 as in (4.3)/(4.13); printed form selectable.",
    "(4.9)/(4.10) are a Lyapunov design, not the solution of (4.8); implemented as printed.",
    "PD (4.21) gains: not given; LQR of the mechanics' linearisation with the Table 4.1 cost.",
    "(5.10)/(5.13): the force is M_t sigma^ (printed sigma_Fts sigma); (5.9): z^_2 = eps K_t(...) (printed K_t(...)).",
    "(5.12): tip innovation (M_p/K_t) sigma^_1 - x^_1t (printed sigma^_1 - M_p^-1 K_t x^_1t, an acceleration).",
]


def _rel(path: Path, out: Path) -> str:
    return str(path.relative_to(out))


def _roa_accuracy(roa: dict) -> str:
    """How the region-of-attraction runs were made accurate: error control, or failures
    repeated at smaller fixed steps."""
    if roa.get("dt_finest") is None:
        (lin, non), (m_lin, m_non) = roa["rtol"], roa["integrators"]
        return f"error-controlled: {m_lin} at rtol {lin:g} (linear), {m_non} at rtol {non:g} (nonlinear)"
    return f"failures confirmed down to dt = {roa['dt_finest']:.2g} s"


def build(model: ModelFile, out: Path, quick: bool = False) -> Path:
    missing = [s for s in ("linear", "nonlinear") if s not in model.scenarios]
    if missing:
        raise InputError(f"{model.name}: report: needs the scenarios 'linear' and 'nonlinear' (the ε sweeps and the "
                         f"region of attraction compare them); missing: {', '.join(missing)}")
    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    say = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    t_end = 1e-3 if quick else model.simulation.t_end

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
    eps_figs = [F.epsilon_figure(sweep, c, fig_dir, model=model) for c in ("linear", "nonlinear")]
    comp = {c: results[(c, "raster")] for c in ("linear", "nonlinear", "pd") if c in model.scenarios}
    comp_fig = F.comparison_figure(comp, fig_dir, model=model)

    say("report: region of attraction ...")
    if quick:
        roa = A.region_of_attraction(model, heights_nm=(-1.45, -1.35, -1.0, 3.0, 100.0), laterals_nm=(0.0, 300.0), t_end=5e-4)
    else:
        roa = A.region_of_attraction(
            model, heights_nm=(-1.5, -1.48, -1.45, -1.42, -1.38, -1.35, -1.3, -1.2, -1.0, -0.5, 0.5, 1, 3, 10, 100, 1000),
            laterals_nm=(0.0, 30.0, 3000.0))
    roa_fig = F.roa_figure(roa, fig_dir, axes_from_model(model.plant)[1].z_b * 1e9, model=model)

    say("report: what the instrument sees ...")
    views = A.instrument_views(model, t_end) if "nonlinear" in model.scenarios else []
    inst_fig = F.instrument_figure(views, fig_dir, model=model) if views else None

    text = _render(_Sections(model, out, results, figure_groups, sweep, eps_figs, comp_fig, roa, roa_fig, t_end))
    text += _instrument_section(model, out, views, inst_fig)
    say("report: robustness sweeps (Hamaker constants, Monte Carlo) ...")
    text += robustness_section(model, out, quick)
    say("report: imaging (frames over a step, a lattice and two materials) ...")
    text += imaging_section(model, out, quick)
    path = out / "report.md"
    path.write_text(text)
    say(f"report: wrote {path}")
    return path


def _instrument_section(model: ModelFile, out: Path, views: list[dict], fig: Path | None) -> str:
    """The report's "what the instrument sees" section: the table of the views of
    ``afmgen.report.analysis.instrument_views`` and their figure."""
    if not views:
        return ""
    L = ["", "## What the instrument sees", "",
         "The nonlinear controller's raster run as an instrument would make it: first ideal (continuous law, the "
         "thesis' unbounded amplifier), then with the model file's amplifier range, then with the float32 firmware "
         "library in the loop at the 1 MHz option (law \"dlqr\", docs/firmware.md), zero-order hold, white noise of "
         f"{', '.join(f'{k} {v * 1e12:g} pm' for k, v in A.INSTRUMENT_NOISE.items())} (seed {A.INSTRUMENT_SEED}) and an "
         f"{A.INSTRUMENT_ADC_BITS}-bit ADC over ±{A.INSTRUMENT_ADC_RANGE * 1e9:g} nm on the measured positions. "
         "Peaks are over every step; the line RMS leaves out the turnarounds (5 % of the line period around each "
         "reversal and y step).", "",
         "| run | Ts [s] | peak abs(u) x/y/z [V] | amplifier clipped (max axis) | RMS abs(e_1) x/y, last line [pm] | "
         "peak abs(e_1) z after the first line [pm] | final abs(e_1) z [pm] | flags |", "|---|---|---|---|---|---|---|---|"]
    for v in views:
        r = v["result"]
        if r is None or not len(r.t):
            L.append(f"| {v['label']} | – | – | – | – | – | – | fault: {v['fault']} |")
            continue
        m = r.meta
        ts = f"{m['sampled']['Ts']:g}" if "sampled" in m else "continuous"
        last = line_tracking(r)[-1]
        late = r.t >= m["reference_parameters"]["line_period"]
        pz = f"{np.max(np.abs(r.e_1[late, 2])) * 1e12:.3g}" if late.any() else "–"
        flags = "; ".join(m["flags"]) or ("fault: " + v["fault"] if v["fault"] else "none")
        L.append(f"| {v['label']} | {ts} | {'/'.join(f'{u:.3g}' for u in m['peak_abs_u'])} | "
                 f"{max(m['amplifier_saturated_fraction']):.3g} | {'/'.join(f'{e * 1e12:.3g}' for e in last['rms'])} | "
                 f"{pz} | {abs(r.e_1[-1, 2]) * 1e12:.3g} | {flags} |")
    if fig is not None:
        L += ["", f"![what the instrument sees]({_rel(fig, out)})"]
    return "\n".join(L) + "\n"


@dataclass
class _Sections:
    """What the report's main sections are rendered from: the runs, the sweeps and their figures."""
    model: ModelFile
    out: Path
    results: dict
    groups: dict
    sweep: dict
    eps_figs: list[Path]
    comp_fig: Path
    roa: dict
    roa_fig: Path
    t_end: float


def _settling_claim(model: ModelFile, results: dict) -> str:
    """The claims-table row on convergence within a few milliseconds (2 % settling times)."""
    settle = {}
    for sc in model.scenarios:
        r = results[(sc, "zero")]
        settle[sc] = [A.settling_time(r.t, r.e1[:, i]) for i in range(3)]
    worst = max(max(v) for v in settle.values())
    return ("| convergence \"within a few milliseconds\" (ch. 3-5) | 2 % settling times of e_1 per axis: "
            + "; ".join(f"{sc} " + "/".join(f"{s * 1e6:.0f}" for s in v) + " µs" for sc, v in settle.items())
            + f" | {'holds' if worst < 5e-3 else 'does not hold'}: slowest {worst * 1e6:.0f} µs |")


def _roa_verdict(model: ModelFile, roa: dict) -> str:
    """Whether raising the initial conditions breaks the linear controller but not the nonlinear one."""
    b, grid = roa["boundary"], roa["grid"]
    ini = model.initial
    h0, l0 = ini.x_t[2] * 1e9, ini.x_t[0] * 1e9  # Table 3.2 height and lateral start [nm]
    # raised: neither coordinate below Table 3.2's start, at least one above it
    raised = [(h, lat) for h in roa["heights_nm"] for lat in roa["laterals_nm"] if h >= h0 and lat >= l0 and (h > h0 or lat > l0)]
    lin_raised = [(h, lat) for h, lat in raised if grid[("linear", float(h), float(lat))] != "converged"]
    nl_raised = [(h, lat) for h, lat in raised if grid[("nonlinear", float(h), float(lat))] != "converged"]
    if lin_raised and not nl_raised:
        verdict = f"holds: linear fails from raised starts {lin_raised} (nm) where nonlinear converges"
    elif not lin_raised:
        verdict = (f"not reproduced for raised starts (height up to {max(roa['heights_nm'])} nm, lateral up to "
                   f"{max(roa['laterals_nm'])} nm): both converge")
    else:
        verdict = f"mixed: linear fails from {lin_raised}, nonlinear from {nl_raised} (nm)"
    near = b["linear_only_fails_nm"]
    if near:
        verdict += f"; closer to the sample than Table 3.2, only the linear controller fails, at x_tz,0 = {near} nm"
    return verdict


def _roa_claim(model: ModelFile, roa: dict) -> str:
    """The claims-table row on raised initial conditions (the region-of-attraction grid)."""
    grid = roa["grid"]
    verdict = _roa_verdict(model, roa)
    counts = {c: {o: sum(1 for k, v in grid.items() if k[0] == c and v == o) for o in sorted(set(grid.values()))}
              for c in ("linear", "nonlinear")}
    return ("| \"when the initial conditions were raised … the system would go unstable with the linear controller\" (3.4) | "
            f"grid x_tz,0 ∈ {roa['heights_nm']} nm × x_tx,0 ∈ {roa['laterals_nm']} nm from Table 3.2 (x_tz above "
            f"z_b = {axes_from_model(model.plant)[1].z_b * 1e9:.4g} nm; {_roa_accuracy(roa)}): "
            f"outcomes linear {counts['linear']}, nonlinear {counts['nonlinear']} | {verdict} |")


def _optimality_claim(sweep: dict) -> list[str]:
    """The claims-table row on near-optimality (J_c/V_s as epsilon shrinks), if any nonlinear run has J_c."""
    rows = [r for r in sweep["table"] if r["controller"] == "nonlinear" and "J_c" in r]
    if len(rows) == 1:
        r = rows[0]
        return ["| near-optimality, J_c → V_s(e_0) as ε → 0 (Theorem 4.2.1) | "
                f"ε = {r['epsilon']:g}: J_c/V_s = {r['J_c'] / r['V_s']:.4f} | one ε only: "
                "the nonlinear runs at the other ε did not complete (ε table below), so no trend can be read |"]
    if not rows:
        return []
    gap = [abs(r["J_c"] / r["V_s"] - 1) for r in rows]
    shrinks = all(b_ < a_ for a_, b_ in zip(gap, gap[1:]))
    verdict = "|J_c/V_s − 1| shrinks at every step of ε toward 0" if shrinks else "|J_c/V_s − 1| does not shrink monotonically with ε"
    return ["| near-optimality, J_c → V_s(e_0) as ε → 0 (Theorem 4.2.1) | "
            + "; ".join(f"ε = {r['epsilon']:g}: J_c/V_s = {r['J_c'] / r['V_s']:.4f}" for r in rows)
            + f" | {verdict}"
            + f" ({rows[0]['J_c'] / rows[0]['V_s']:.4g} → {rows[-1]['J_c'] / rows[-1]['V_s']:.4g})"
            + ("" if abs(rows[-1]["J_c"] / rows[-1]["V_s"] - 1) < 0.05 else "; not within 5 % of 1 at the smallest ε") + " |"]


def _recovery_claims(model: ModelFile, results: dict) -> list[str]:
    """The claims-table rows on output feedback recovering state feedback, one per observer scenario."""
    L = []
    sf = results.get(("nonlinear", "raster"))
    for sc in ("combined-hgo", "cascaded-ehgo"):
        if sc in model.scenarios and sf is not None:
            of = results[(sc, "raster")]
            sat = np.isclose(np.abs(of.u), np.array(of.meta["u_max"]), rtol=1e-12).any(axis=1)
            t_sat = float(of.t[sat].max()) if sat.any() else 0.0
            d = A.trajectory_distance(of, sf, t_min=t_sat)
            peak = np.abs(sf.x_t[sf.t >= t_sat]).max(axis=0)
            ok = bool(np.all(d <= 0.02 * peak))
            when = f"after the saturation ends (t = {t_sat * 1e6:.3g} µs)" if t_sat > 0 else "over the whole run (no recorded row saturated)"
            L.append(f"| output feedback recovers state feedback (ch. 5), {sc} | {when}: "
                     "max abs(x_t^OF − x_t^SF) = " + "/".join(f"{v * 1e9:.3g}" for v in d) + " nm (x/y/z) against peaks "
                     + "/".join(f"{v * 1e9:.3g}" for v in peak)
                     + f" nm | {'recovers (within 2 % per axis)' if ok else 'differs by more than 2 % of the state-feedback peak'} |")
    return L


def _claims(s: _Sections) -> list[str]:
    """The section "Claims checked": one table row per claim of the thesis."""
    L = ["## Claims checked", "", "| claim (thesis) | measured | verdict |", "|---|---|---|"]
    L.append(_settling_claim(s.model, s.results))
    L.append(_roa_claim(s.model, s.roa))
    L += _optimality_claim(s.sweep)
    L += _recovery_claims(s.model, s.results)
    L.append("")
    return L


def _sweep_row(r: dict) -> str:
    """One row of the epsilon comparison table."""
    st = "/".join(f"{s * 1e6:.0f}" for s in r.get("settling_s", [])) or "–"
    dt = "–" if r["dt"] is None else f"{r['dt']:.2g}"
    if "J_c" in r:
        jc, vs = f"{r['J_c']:.4g}", f"{r['V_s']:.4g}"
    elif r["error"]:
        jc = vs = "–"
    else:  # J_c and V_s are defined for the nonlinear design (4.19) only
        jc = vs = "n/a (cost (4.19) of the nonlinear design)"
    return f"| {r['controller']} | {r['epsilon']:g} | {dt} | {st} | {jc} | {vs} | {r['error'] or ''} |"


def _sweeps(s: _Sections) -> list[str]:
    """The section "Sweeps": the epsilon table, the comparison and region-of-attraction figures."""
    b, grid = s.roa["boundary"], s.roa["grid"]
    L = ["## Sweeps", "", "### ε comparison (Figs. 3.11, 4.11; z_1,0 = 0)", "",
         "| controller | ε | dt [s] | settling x/y/z [µs] | J_c | V_s(e_0) | note |", "|---|---|---|---|---|---|---|"]
    L += [_sweep_row(r) for r in s.sweep["table"]]
    L += ["", *[f"![{p.stem}]({_rel(p, s.out)})" for p in s.eps_figs], "", "### Controller comparison (Fig. 4.12)", "",
          f"![controller comparison]({_rel(s.comp_fig, s.out)})", "", "### Region of attraction", "",
          f"![region of attraction]({_rel(s.roa_fig, s.out)})", ""]
    for c in ("linear", "nonlinear"):
        bad = sorted({(k[1], v) for k, v in grid.items() if k[0] == c and v != "converged"})
        L.append(f"- {c}: converges at every lateral offset for x_tz,0 ∈ {b[c]['converges_for_heights_nm']} nm; "
                 f"otherwise (height nm, outcome): {bad or 'none'}.")
    L.append("")
    return L


def _scenario_figures(s: _Sections) -> list[str]:
    """The section of figures per scenario (raster reference), with each run's settings."""
    L = ["## Figures per scenario (raster reference)", ""]
    for sc, files in s.groups.items():
        meta = s.results[(sc, "raster")].meta
        L += [f"### {sc}", "", f"Controller {meta['controller']}, observer {meta['observer'] or 'none'}, "
              f"{meta['integrator']} dt = {meta['dt']:g} s, generated code sha256 `{meta['code_sha256'][:16]}…`.", ""]
        L += [f"![{p.stem}]({_rel(p, s.out)})" for p in files] + [""]
    return L


def _parameters(model: ModelFile) -> list[str]:
    """The section "Parameter set": the plant's parameters, K_t, z_b and the initial state."""
    p = model.plant
    axes, tip = axes_from_model(model.plant)
    L = ["## Parameter set", "", "| symbol | value | unit |", "|---|---|---|"]
    for k, unit in (("m_t", "kg"), ("m_p", "kg"), ("k_t_star", "N/m"), ("k_p", "N/m"), ("c_t", "N s/m"), ("c_p", "N s/m"),
                    ("T", "N/V"), ("r_t", "m"), ("A_H", "J"), ("R_H", "J m^6"), ("epsilon", "1")):
        v = getattr(p, k)
        shown = (f"{v[0]:g}" if len(set(v)) == 1 else " / ".join(f"{x:g}" for x in v)) if isinstance(v, tuple) else f"{v:g}"
        L.append(f"| {k} | {shown} | {unit} |")
    L += [f"| K_t = K_t*/ε² | {axes[0].k_t:g} | N/m |", f"| z_b | {tip.z_b:.5g} | m |",
          f"| initial state (x_t, v_t, x_p, v_p) | {', '.join(f'{x:.3g}' for x in initial_state(model)[[0, 3, 6, 9]])} | SI |", ""]
    return L


def _hashes_and_deviations(model: ModelFile, results: dict) -> list[str]:
    """The sections on the generated-code hashes and the deviations from the printed thesis."""
    L = ["## Generated-code hashes", "", "| scenario | code sha256 |", "|---|---|"]
    for sc in model.scenarios:
        L.append(f"| {sc} | `{results[(sc, 'raster')].meta['code_sha256']}` |")
    L += ["", "## Deviations from the printed thesis", "", *[f"- {d}" for d in deviations(model)],
          "", "Details: docs/design.md, docs/observers.md.", ""]
    return L


def _render(s: _Sections) -> str:
    """The report's main text, from the title to the deviations from the thesis."""
    model = s.model
    L = ["# afmgen: the thesis' results, reproduced", "",
         f"Model file `{model.name}` (sha256 `{model.sha256[:16]}…`), Table 3.2 start, horizon {s.t_end * 1e3:g} ms. "
         "All numbers below were measured by this run.", ""]
    L += _claims(s)
    L += _sweeps(s)
    L += _scenario_figures(s)
    L += _parameters(model)
    L += _hashes_and_deviations(model, s.results)
    return "\n".join(L)
