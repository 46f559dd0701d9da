"""`afmgen report`: figures, sweeps and the thesis' claims checked, as out/report.md.

Runs every scenario (raster reference, as the thesis' figures; and zero reference for the
settling times), the epsilon sweeps, the controller comparison and the region of
attraction, draws the figures (afmgen.report.figures) and writes a Markdown report with the
figures inlined, the parameter set, the generated-code hashes and the deviations from
the thesis. A scenario integrated at a fixed step (no error control) is run again at half
and a quarter of its step, and its numbers are given with their spread over the three. A
scenario the report cannot run (unstable loop, a step beyond its stability bound, a run
that faults) is left out and listed with its reason; ``build(full=False)`` is the short
report of ``make demo``.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from afmgen.errors import AfmgenError, InputError, SimulationFault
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


class ReportIncomplete(AfmgenError):
    """The report was written, but without some scenarios (exit code 1): ``refused`` maps
    each one left out to its reason (an unstable loop, or the fault of its run), and
    ``path`` is the report written."""

    exit_code = 1

    def __init__(self, message: str, path: Path, refused: dict[str, str]):
        super().__init__(message)
        self.path, self.refused = path, refused


def refusals(model: ModelFile) -> dict[str, str]:
    """The scenarios the report cannot run, each with its reason: a linearised closed loop
    that is unstable (the check that refuses its build, as ``afmgen simulate`` does without
    --force), or a fixed step beyond its method's stability bound on that loop."""
    from afmgen.design.description import describe  # noqa: PLC0415
    from afmgen.run.build import checked  # noqa: PLC0415

    out = {}
    for sc in model.scenarios:
        desc = describe(model, sc)
        verdict = checked(desc, firmware=False)
        if not verdict.safe:
            out[sc] = verdict.reason
        elif A.fixed_step(model, sc):
            opts = model.scenario(sc).options
            h, _ = A.stable_step(desc, opts.integrator)
            if opts.dt > h:
                out[sc] = (f"its step dt = {opts.dt:g} s is beyond the stability bound of {opts.integrator} on its "
                           f"closed loop (largest stable step {h:.4g} s); use a smaller dt in its [scenarios] entry")
    return out


def _draw_groups(model: ModelFile, results: dict, scenarios: list[str], fig_dir: Path) -> dict:
    """The per-scenario figure groups (raster runs), drawn on every core."""
    jobs = [(model, results[(sc, "raster")], fig_dir) for sc in scenarios]
    workers = min(len(jobs), os.cpu_count() or 1)
    if workers <= 1:
        return {sc: F.scenario_groups(*job) for sc, job in zip(scenarios, jobs)}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return dict(zip(scenarios, pool.map(F.scenario_groups, *zip(*jobs))))


def build(model: ModelFile, out: Path, quick: bool = False, full: bool = True) -> Path:
    """Run the report's studies and write ``out/report.md`` with its figures; returns its path.

    ``quick``: shorter horizons and coarser sweeps. ``full=False`` (the demo) leaves out the
    region of attraction, what the instrument sees, the robustness sweeps and the imaging
    section, which ``afmgen report`` runs. A scenario whose loop is unstable, or whose run
    faults, is left out of every section and listed with its reason (one stderr line each);
    the report is then written and ReportIncomplete raised (exit code 1). InputError when
    no scenario can run (nothing is written)."""
    missing = [s for s in ("linear", "nonlinear") if s not in model.scenarios]
    if missing:
        raise InputError(f"{model.name}: report: needs the scenarios 'linear' and 'nonlinear' (the ε sweeps and the "
                         f"region of attraction compare them); missing: {', '.join(missing)}")
    say = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    refused = refusals(model)
    if len(refused) == len(model.scenarios):
        raise InputError(f"{model.name}: report: no scenario can run: "
                         + "; ".join(f"{sc}: {why}" for sc, why in refused.items())
                         + "; fix the model file (its [plant], the controller weights or the steps)")
    for sc, why in refused.items():
        say(f"report: {sc}: refused: {why}; left out of the report")
    t_end = 1e-3 if quick else model.simulation.t_end
    record_every = 100 if quick else 200

    say("report: scenarios (raster and zero reference) ...")
    results, ladders, faults = {}, {}, []
    for sc in model.scenarios:
        if sc in refused:
            continue
        for ref in ("raster", "zero"):
            try:
                results[(sc, ref)] = A.simulate(model, sc, reference=ref, t_end=t_end, record_every=record_every)
                if A.fixed_step(model, sc):  # no error control: the same run at dt/2 and dt/4 measures its accuracy
                    ladders[(sc, ref)] = A.step_ladder(model, sc, ref, t_end, record_every, base=results[(sc, ref)])
            except AfmgenError as exc:
                refused[sc] = f"its {ref}-reference run failed: {exc}"
                faults.append(sc)
                say(f"report: {sc}: {refused[sc]}; left out of the report")
                break
    ran = [sc for sc in model.scenarios if sc not in refused]
    if not ran:  # every run that started faulted (exit 3); nothing is written
        raise SimulationFault(f"{model.name}: report: no scenario ran to its end: "
                              + "; ".join(f"{sc}: {why}" for sc, why in refused.items()))
    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    figure_groups = _draw_groups(model, results, ran, fig_dir)

    say("report: epsilon sweep ...")
    sweep = A.epsilon_sweep(model, t_end=5e-4 if quick else 2e-3, epsilons=(0.1, 0.02) if quick else A.EPSILONS)
    eps_figs = [F.epsilon_figure(sweep, c, fig_dir, model=model) for c in ("linear", "nonlinear")]
    comp = {c: results[(c, "raster")] for c in ("linear", "nonlinear", "pd") if c in ran}
    comp_fig = F.comparison_figure(comp, fig_dir, model=model)

    roa = roa_fig = None
    roa_controllers = [c for c in ("linear", "nonlinear") if c in ran]
    if full and roa_controllers:
        say("report: region of attraction ...")
        if quick:
            roa = A.region_of_attraction(model, heights_nm=(-1.45, -1.35, -1.0, 3.0, 100.0), laterals_nm=(0.0, 300.0),
                                         t_end=5e-4, controllers=roa_controllers)
        else:
            roa = A.region_of_attraction(
                model, heights_nm=(-1.5, -1.48, -1.45, -1.42, -1.38, -1.35, -1.3, -1.2, -1.0, -0.5, 0.5, 1, 3, 10, 100,
                                   1000),
                laterals_nm=(0.0, 30.0, 3000.0), controllers=roa_controllers)
        roa_fig = F.roa_figure(roa, fig_dir, axes_from_model(model.plant)[1].z_b * 1e9, model=model)

    views, inst_fig = [], None
    if full and "nonlinear" in ran:
        say("report: what the instrument sees ...")
        views = A.instrument_views(_only(model, ran), t_end)
        inst_fig = F.instrument_figure(views, fig_dir, model=model) if views else None

    sections = _Sections(model, out, results, figure_groups, sweep, eps_figs, comp_fig, roa, roa_fig, t_end,
                         ladders=ladders, refused=refused, full=full)
    text = _render(sections)
    text += _instrument_section(model, out, views, inst_fig)
    if full:
        kept = _only(model, ran)
        say("report: robustness sweeps (Hamaker constants, Monte Carlo) ...")
        text += _section_or_note("Robustness", "nonlinear" in ran, lambda: robustness_section(kept, out, quick), say,
                                 "the Monte Carlo study runs the nonlinear controller, which was left out")
        say("report: imaging (frames over a step, a lattice and two materials) ...")
        imaged = [sc for sc in (IMAGING_QUICK if quick else ran) if sc in ran]
        text += _section_or_note("Imaging", bool(imaged), lambda: imaging_section(kept, out, quick), say,
                                 f"the short report scans {' and '.join(IMAGING_QUICK)}, which were left out")
    path = out / "report.md"
    path.write_text(text)
    say(f"report: wrote {path}")
    if refused:
        raise ReportIncomplete(f"report: wrote {path} without {len(refused)} of {len(model.scenarios)} scenarios "
                               f"({', '.join(refused)}: each named above with its reason, and in the report)",
                               path, refused)
    return path


IMAGING_QUICK = ("nonlinear", "combined-hgo")  # the scenarios afmgen.report.imaging scans with quick


def _only(model: ModelFile, scenarios: list[str]) -> ModelFile:
    """The model with only ``scenarios`` (the studies that run every scenario skip the refused ones)."""
    if len(scenarios) == len(model.scenarios):
        return model
    return dataclasses.replace(model, scenarios=type(model.scenarios)({s: model.scenarios[s] for s in scenarios}))


def _section_or_note(title: str, possible: bool, make, say, why_not: str) -> str:
    """A study's section, or a short section saying why it is missing (a failure named on stderr)."""
    if not possible:
        say(f"report: {title.lower()}: not run: {why_not}")
        return f"\n## {title}\n\nNot run: {why_not}.\n"
    try:
        return make()
    except AfmgenError as exc:
        say(f"report: {title.lower()}: failed: {exc}")
        return f"\n## {title}\n\nFailed: {exc}\n"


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
    roa: dict | None  # None: not run (the demo, or a controller left out)
    roa_fig: Path | None
    t_end: float
    ladders: dict = dataclasses.field(default_factory=dict)  # (scenario, reference) -> runs at dt, dt/2, dt/4
    refused: dict = dataclasses.field(default_factory=dict)  # scenario -> why it was left out
    full: bool = True

    @property
    def ran(self) -> list[str]:
        return [sc for sc in self.model.scenarios if sc not in self.refused]


def _steps_text(runs: list) -> str:
    """The steps of a ladder of runs, "dt = 2e-09/1e-09/5e-10 s"."""
    return "dt = " + "/".join(f"{h:g}" for h in A.ladder_steps(runs)) + " s"


def with_spread(values: list, scale: float, unit: str, runs: list | None, digits: str = ".3g",
                resolution: float = 0.0) -> str:
    """Per-axis numbers ``values[0]`` (x/y/z) in ``unit`` (SI times ``scale``), and when the
    run has no error control (``runs``: its ladder of steps), their spread over the ladder,
    "308/308/96 µs (± 4/4/1 µs over dt = 2e-09/1e-09/5e-10 s)"; a spread below ``resolution``
    (SI: what the number is read to, e.g. the rows' spacing) is written "< resolution"."""
    text = "/".join(f"{v * scale:{digits}}" for v in np.atleast_1d(values[0])) + f" {unit}"
    if runs is None:
        return text
    d = np.atleast_1d(A.spread(values))
    shown = [f"<{resolution * scale:.2g}" if v < resolution else f"{v * scale:.2g}" for v in d]
    return text + " (± " + "/".join(shown) + f" {unit} over {_steps_text(runs)})"


def _settling(r) -> list[float]:
    return [A.settling_time(r.t, r.e1[:, i]) for i in range(3)]


def _settling_claim(model: ModelFile, results: dict, ladders: dict | None = None, scenarios=None) -> str:
    """The claims-table row on convergence within a few milliseconds (2 % settling times);
    a scenario run at a fixed step gives its spread over the step halved twice."""
    ladders = ladders or {}
    settle, text = {}, {}
    for sc in scenarios or model.scenarios:
        runs = ladders.get((sc, "zero"))
        values = [_settling(r) for r in runs] if runs else [_settling(results[(sc, "zero")])]
        settle[sc] = max(np.max(v) for v in values)
        row = float(runs[0].t[1] - runs[0].t[0]) if runs else 0.0  # settling is read on the rows
        text[sc] = f"{sc} " + with_spread(values, 1e6, "µs", runs, ".0f", resolution=row)
    worst = max(settle.values())
    return ("| convergence \"within a few milliseconds\" (ch. 3-5) | 2 % settling times of e_1 per axis: "
            + "; ".join(text.values())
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


ROA_CLAIM = ("| \"when the initial conditions were raised … the system would go unstable with the linear controller\" "
             "(3.4) | ")


def _roa_claim(model: ModelFile, roa: dict | None, refused: dict | None = None) -> str:
    """The claims-table row on raised initial conditions (the region-of-attraction grid)."""
    left_out = [c for c in ("linear", "nonlinear") if c in (refused or {})]
    if left_out:
        return ROA_CLAIM + f"not measured: {' and '.join(left_out)} left out (below) | not checked |"
    if roa is None:
        return ROA_CLAIM + "not measured in this short run: `afmgen report` (`make report`) runs the grid | not checked |"
    grid = roa["grid"]
    verdict = _roa_verdict(model, roa)
    counts = {c: {o: sum(1 for k, v in grid.items() if k[0] == c and v == o) for o in sorted(set(grid.values()))}
              for c in ("linear", "nonlinear")}
    return (ROA_CLAIM + f"grid x_tz,0 ∈ {roa['heights_nm']} nm × x_tx,0 ∈ {roa['laterals_nm']} nm from Table 3.2 (x_tz above "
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


def _recovery(of, sf) -> tuple[float, np.ndarray, np.ndarray]:
    """(end of the saturation [s], max |x_t^OF - x_t^SF| after it per axis [m], the state-feedback peak after it [m])."""
    sat = np.isclose(np.abs(of.u), np.array(of.meta["u_max"]), rtol=1e-12).any(axis=1)
    t_sat = float(of.t[sat].max()) if sat.any() else 0.0
    return t_sat, A.trajectory_distance(of, sf, t_min=t_sat), np.abs(sf.x_t[sf.t >= t_sat]).max(axis=0)


def _recovery_claims(model: ModelFile, results: dict, ladders: dict | None = None) -> list[str]:
    """The claims-table rows on output feedback recovering state feedback, one per observer
    scenario that ran. For a scenario at a fixed step, the distance comes with its spread over
    the step halved twice, and the verdict holds only if it holds over that spread."""
    L = []
    ladders = ladders or {}
    sf = results.get(("nonlinear", "raster"))
    for sc in ("combined-hgo", "cascaded-ehgo"):
        if (sc, "raster") in results and sf is not None:
            runs = ladders.get((sc, "raster"))
            measured = [_recovery(of, sf) for of in (runs or [results[(sc, "raster")]])]
            t_sat, d, peak = measured[0]
            dist = [m[1] for m in measured]
            spread = A.spread(dist) if runs else np.zeros(3)
            if np.all(d + spread <= 0.02 * peak):
                verdict = "recovers (within 2 % per axis)"
            elif np.any(d - spread > 0.02 * peak):
                verdict = "differs by more than 2 % of the state-feedback peak"
            else:
                verdict = "not decided: 2 % of the state-feedback peak lies within the spread over the steps"
            when = (f"after the saturation ends (t = {t_sat * 1e6:.3g} µs"
                    + (", at " + "/".join(f"{m[0] * 1e6:.3g}" for m in measured) + f" µs over {_steps_text(runs)})"
                       if runs else ")")) if t_sat > 0 else "over the whole run (no recorded row saturated)"
            L.append(f"| output feedback recovers state feedback (ch. 5), {sc} | {when}: "
                     "max abs(x_t^OF − x_t^SF) = " + with_spread(dist, 1e9, "nm", runs) + " (x/y/z) against peaks "
                     + "/".join(f"{v * 1e9:.3g}" for v in peak) + f" nm | {verdict} |")
    return L


def _claims(s: _Sections) -> list[str]:
    """The section "Claims checked": one table row per claim of the thesis."""
    L = ["## Claims checked", "", "| claim (thesis) | measured | verdict |", "|---|---|---|"]
    L.append(_settling_claim(s.model, s.results, s.ladders, s.ran))
    L.append(_roa_claim(s.model, s.roa, s.refused))
    L += _optimality_claim(s.sweep)
    L += _recovery_claims(s.model, s.results, s.ladders)
    L.append("")
    if s.ladders:
        names = sorted({sc for sc, _ in s.ladders})
        L += [f"{', '.join(names)} run{'s' if len(names) == 1 else ''} at a fixed step without error control "
              "(docs/integrators.md): its numbers are given with their spread, the largest difference from the run at "
              "its own step over the same run at half and a quarter of the step (the dt listed)."
              + (" The robustness and imaging sections run it at its own step only: read its numbers there to the "
                 "accuracy its figures section states (the difference of x_t between the steps)." if s.full else ""), ""]
    return L


def _left_out(s: _Sections) -> list[str]:
    """The section listing the scenarios left out of the report, with their reasons."""
    if not s.refused:
        return []
    L = ["## Scenarios left out", "", "| scenario | reason |", "|---|---|"]
    L += [f"| {sc} | {why} |" for sc, why in s.refused.items()]
    return L + ["", "Every section below shows the other scenarios only.", ""]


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
    L = ["## Sweeps", "", "### ε comparison (Figs. 3.11, 4.11; z_1,0 = 0)", "",
         "| controller | ε | dt [s] | settling x/y/z [µs] | J_c | V_s(e_0) | note |", "|---|---|---|---|---|---|---|"]
    L += [_sweep_row(r) for r in s.sweep["table"]]
    L += ["", *[f"![{p.stem}]({_rel(p, s.out)})" for p in s.eps_figs], "", "### Controller comparison (Fig. 4.12)", "",
          f"![controller comparison]({_rel(s.comp_fig, s.out)})", "", "### Region of attraction", ""]
    if s.roa is None:
        why = ("linear or nonlinear left out" if any(c in s.refused for c in ("linear", "nonlinear"))
               else "not run in this short report; `afmgen report` (`make report`) runs it")
        return L + [f"Not measured: {why}.", ""]
    b, grid = s.roa["boundary"], s.roa["grid"]
    L += [f"![region of attraction]({_rel(s.roa_fig, s.out)})", ""]
    for c in s.roa["controllers"]:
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
        runs = s.ladders.get((sc, "raster"))
        if runs:
            pairs = A.ladder_trajectory_spread(runs)
            steps = A.ladder_steps(runs)
            L += ["Accuracy (fixed step, no error control): these curves are not determined to the line width. "
                  "The largest difference of x_t between the runs at neighbouring steps, relative to each axis' peak "
                  "abs(x_t) (x/y/z): "
                  + "; ".join(f"dt = {a:g} vs {b:g} s: " + "/".join(f"{v * 100:.2g}" for v in d) + " %"
                              for a, b, d in zip(steps, steps[1:], pairs)) + ".", ""]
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
        if (sc, "raster") in results:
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
    L += _left_out(s)
    L += _claims(s)
    L += _sweeps(s)
    L += _scenario_figures(s)
    L += _parameters(model)
    L += _hashes_and_deviations(model, s.results)
    return "\n".join(L)
