"""`afmgen verify`: every assumption of the design checked, with constants, and the
closed-loop spectra; writes report.md, verify.json and Figures A.1-A.11, B.1.

Stages: ``afmgen.verify.conditions`` (Appendices A and B over the domain D, epsilon*),
``afmgen.verify.spectrum`` (eigenvalues by two methods, separation, stable RK4 step). This
module only assembles, draws and writes. Every condition has a kind (``conditions.KIND``):
*necessary* or *sufficient-only*. Exit status of the command (:func:`exit_code`): 0 when
every necessary condition holds (with ``strict``, every condition), 1 otherwise, 2 for bad
input; an expect file (:func:`read_expect`) lists conditions allowed to fail.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from afmgen.verify import conditions as C  # noqa: E402
from afmgen.modelfile.types import ModelFile  # noqa: E402
from afmgen.errors import AfmgenError, InputError  # noqa: E402
from afmgen.verify.spectrum import Spectrum, spectrum  # noqa: E402


@dataclass
class Verification:
    model: ModelFile
    conditions: C.Conditions
    spectra: dict[str, Spectrum | str]  # scenario -> spectrum, or why it could not be computed

    @property
    def passed(self) -> bool:
        """Every condition holds and every scenario's loop is shown stable (both kinds)."""
        return not self.failing()

    @property
    def necessary_passed(self) -> bool:
        """Every necessary condition holds (the default exit status, :func:`exit_code`)."""
        return not self.failing(C.NECESSARY)

    def ids(self) -> list[str]:
        """Every condition id: the results of ``conditions``, then one per scenario's spectrum."""
        return [r.id for r in self.conditions.results] + [C.spectrum_id(sc) for sc in self.spectra]

    def failing(self, kind: str | None = None) -> list[str]:
        """Ids of the conditions that fail (a spectrum fails unless it is shown stable),
        of ``kind`` only if given."""
        out = [r.id for r in self.conditions.results if not r.passed]
        out += [C.spectrum_id(sc) for sc, s in self.spectra.items() if not (isinstance(s, Spectrum) and s.stable)]
        return [cid for cid in out if kind is None or C.kind(cid)[0] == kind]


def known_ids(scenarios=None) -> list[str]:
    """The condition ids an expect file may name: every condition of ``conditions`` and the
    spectrum of each scenario in ``scenarios`` (if None, "spectrum (NAME)" for any NAME)."""
    return list(C.ORDER) + ([C.spectrum_id(sc) for sc in scenarios] if scenarios is not None else [])


def _known(cid: str, scenarios) -> bool:
    if cid in C.KIND:
        return True
    if scenarios is not None:
        return cid in {C.spectrum_id(sc) for sc in scenarios}
    return cid.startswith("spectrum (") and cid.endswith(")") and len(cid) > len("spectrum ()")


def read_expect(path, scenarios=None) -> set[str]:
    """The condition ids an expect file allows to fail. The file is TOML with one key,
    ``allowed_to_fail = ["2.3.1(c)", ...]`` (ids as in docs/verify.md; a spectrum is
    "spectrum (SCENARIO)", checked against ``scenarios`` when given). Raises InputError,
    one line naming the file and the bad entry, for an unreadable file, bad TOML, another
    key, or an entry that is not a known id (or is listed twice)."""
    name = Path(path).name
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        raise InputError(f"--expect: cannot read {str(path)!r}: {why}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{name}: not valid TOML: {' '.join(str(exc).split())}") from None
    other = [k for k in data if k != "allowed_to_fail"]
    if other:
        raise InputError(f"{name}: unknown key {other[0]!r}: the only key is allowed_to_fail")
    if "allowed_to_fail" not in data:
        raise InputError(f"{name}: missing key allowed_to_fail (a list of condition ids)")
    entries = data["allowed_to_fail"]
    if not isinstance(entries, list):
        raise InputError(f"{name}: allowed_to_fail: must be a list of condition ids, got {entries!r}")
    out: set[str] = set()
    for x in entries:
        if not isinstance(x, str) or not _known(x, scenarios):
            raise InputError(f"{name}: allowed_to_fail: unknown condition id {x!r} (known: "
                             f"{', '.join(known_ids(scenarios))}"
                             f"{'' if scenarios is not None else ', spectrum (SCENARIO)'})")
        if x in out:
            raise InputError(f"{name}: allowed_to_fail: {x!r} is listed twice")
        out.add(x)
    return out


def exit_code(v: Verification, strict: bool = False, expect=None) -> int:
    """Exit status of `afmgen verify`: 0 when every necessary condition holds (with
    ``strict``, every condition of both kinds), else 1. ``expect``: ids allowed to fail
    (:func:`read_expect`); they count as holding, whatever their kind. An id of ``expect``
    that is not a condition of ``v`` raises InputError."""
    allowed = set(expect or ())
    unknown = sorted(allowed - set(v.ids()))
    if unknown:
        raise InputError(f"expect: unknown condition id {unknown[0]!r} for model {v.model.name}")
    bad = [cid for cid in v.failing() if cid not in allowed and (strict or C.kind(cid)[0] == C.NECESSARY)]
    return 1 if bad else 0


def verify(model: ModelFile, grid: int | None = None, progress: bool = False, certify: bool = False) -> Verification:
    say = (lambda s: print(s, file=sys.stderr, flush=True)) if progress else None  # noqa: E731
    conds = C.check(model, grid=grid, progress=say, certify=certify)
    return Verification(model, conds, spectra(model, say))


def spectra(model: ModelFile, say=None) -> dict[str, Spectrum | str]:
    """Every scenario's closed-loop spectrum, or why it could not be computed."""
    out: dict[str, Spectrum | str] = {}
    for sc in model.scenarios:
        if say:
            say(f"verify: spectrum of {sc} ...")
        try:
            out[sc] = spectrum(model, sc)
        except AfmgenError as exc:
            out[sc] = str(exc)
        except (ArithmeticError, np.linalg.LinAlgError) as exc:  # e.g. no eigenvalue convergence
            out[sc] = f"spectrum could not be computed ({type(exc).__name__}: {exc})"
    return out


# ---------------------------------------------------------------------------------------
# text


def _fmt(x) -> str:
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, float) and not np.isfinite(x):
        return "n/a" if np.isnan(x) else str(x)
    return f"{x:.4g}" if isinstance(x, float) else str(x)


def _short(r: C.Result, n: int = 3) -> str:
    items = list(r.constants.items())[:n]
    return ", ".join(f"{k} = {_fmt(v)}" for k, v in items)


def table(v: Verification) -> str:
    """The one-screen summary."""
    lines = [f"afmgen verify: model {v.model.name}, domain D from {v.conditions.domain.source}", ""]
    lines.append(f"{'condition':<14} {'kind':<15} {'verdict':<7} constants")
    for r in v.conditions.results:
        lines.append(f"{r.id:<14} {r.kind:<15} {'PASS' if r.passed else 'FAIL':<7} {_short(r)}")
    lines.append("")
    sk = C.SPECTRUM_KIND[0]
    lines.append(f"{'scenario':<15} {'kind':<15} {'loop':<13} {'max Re (mp)':>12} {'max Re (Routh)':>15} {'RK4 dt max':>11}")
    for sc, s in v.spectra.items():
        if isinstance(s, str):
            lines.append(f"{sc:<15} {sk:<15} {'n/a':<13} {s}")
            continue
        mp_, rh = s.max_re
        lines.append(f"{sc:<15} {sk:<15} {s.verdict:<13} {mp_:>12.5g} {rh:>15.5g} {s.rk4_step:>11.3g}")
    lines.append("")
    lines.append(_summary(v))
    return "\n".join(lines)


def _summary(v: Verification) -> str:
    """One line: how many conditions fail, of which kind."""
    n_all = len(v.conditions.results) + len(v.spectra)
    nec, suf = v.failing(C.NECESSARY), v.failing(C.SUFFICIENT)
    if not nec and not suf:
        return f"all {n_all} conditions hold (spectra included)"
    parts = []
    if nec:
        parts.append(f"necessary: {', '.join(nec)}")
    if suf:
        parts.append(f"sufficient-only: {', '.join(suf)}")
    head = f"{len(nec) + len(suf)} of {n_all} conditions fail (spectra included); "
    tail = "" if nec else "; every necessary condition holds"
    return head + "; ".join(parts) + tail


def _point(p: dict) -> str:
    return ", ".join(f"{k} {_fmt(val)}" for k, val in p.items())


def _domain_lines(d) -> list[str]:
    """The section on the domain D: its half-widths per axis."""
    out = [f"## Domain D ({d.source})", ""]
    out.append("| axis | e_1 [m] | e_2 [m/s] | z_1 [N] | z_2 [N/s] |")
    out.append("|---|---|---|---|---|")
    for a, name in enumerate(C.AXES):
        out.append(f"| {name} | ±{d.e1[a]:.4g} | ±{d.e2[a]:.4g} | ±{d.z1[a]:.4g} | ±{d.z2[a]:.4g} |")
    out.append("")
    return out


def _conditions_table(c) -> list[str]:
    """The heading of the conditions and their one-row-each table."""
    out = ["## Conditions", ""]
    out.append("Kind: *necessary* (failing it, the loop is unstable or the design breaks) or *sufficient-only* "
               "(a bound of the proof; failing it, the loop may still work). `afmgen verify` exits 1 when a necessary "
               "condition fails; with `--strict` also when a sufficient-only one does (docs/verify.md).")
    out.append("")
    out.append("| condition | kind | verdict | constants | method |")
    out.append("|---|---|---|---|---|")
    for r in c.results:
        consts = "; ".join(f"{k} = {_fmt(val)}" for k, val in r.constants.items())
        out.append(f"| {r.id} {r.title} | {r.kind} | {'PASS' if r.passed else '**FAIL**'} | {consts} | {r.method} |")
    out.append("")
    return out


def _certificate_line(r: C.Result, k: str, cert) -> str:
    """One bound's interval branch-and-bound outcome on the z axis."""
    rel = ">=" if r.bounds[[b.name for b in r.bounds].index(k)].kind == "inf" else "<="
    if cert.status == "proved":
        return (f"- {k} on z: **proved** ratio {rel} {_fmt(cert.constant)} on D by interval branch and "
                f"bound ({cert.cells} cells)")
    if cert.status == "counterexample":
        return (f"- {k} on z: **certified counterexample** to ratio {rel} {_fmt(cert.constant)} at "
                f"e_1 = {cert.point[0]:.6g} m, e_2 = {cert.point[1]:.6g} m/s ({cert.cells} cells)")
    return (f"- {k} on z: not decided by interval branch and bound within {cert.cells} cells "
            f"(ratio {rel} {_fmt(cert.constant)}); the verdict rests on the search")


def _found_lines(r: C.Result) -> list[str]:
    """What was found for each bound: its certificate and its exact and sampled values per axis."""
    out = []
    for k, br in r.found.items():
        if br.certificate is not None:
            out.append(_certificate_line(r, k, br.certificate))
        if br.exact:
            out.append(f"- {k}, per axis: exact {', '.join(f'{a} {_fmt(x)}' for a, x in br.exact.items())}; "
                       f"sampled {', '.join(f'{a} {_fmt(x)}' for a, x in br.sampled.items())}")
    return out


def _matrix_lines(matrix) -> list[str]:
    """The blocks A_2^k B_2 of a condition's matrix, one display equation each."""
    out = ["", "Blocks A_2^k B_2 (6x3 each; rows z_1 x, y, z then z_2 x, y, z; columns u_x, u_y, u_z):", ""]
    for k in range(matrix.shape[1] // 3):
        blk = matrix[:, 3 * k : 3 * k + 3]
        rows = " \\\\ ".join(" & ".join(f"{x:.3g}" for x in row) for row in blk)
        out.append(f"$$ A_2^{{{k}}} B_2 = \\begin{{bmatrix}} {rows} \\end{{bmatrix}} $$")
    return out


def _condition_lines(r: C.Result, figures: dict[str, str]) -> list[str]:
    """One condition's subsection: statement, constants, findings, method and figure."""
    out = [f"### {r.id}: {r.title} — {'PASS' if r.passed else 'FAIL'}", ""]
    out.append(f"$$ {r.statement} $$")
    out.append("")
    out.append(f"- kind: {r.kind} ({C.KIND[r.id][1]})")
    if r.expression:
        out.append("Middle term on the z axis (numbers to 4 digits):")
        out.append("")
        out.append(f"$$ {r.expression} $$")
        out.append("")
    for k, val in r.constants.items():
        w = r.worst.get(k)
        out.append(f"- {k} = {_fmt(val)}" + (f" (worst point: {_point(w)})" if w else ""))
    out.extend(_found_lines(r))
    out.append(f"- method: {r.method}")
    if r.detail:
        out.append(f"- why it fails: {r.detail}")
    if r.matrix is not None:
        out.extend(_matrix_lines(r.matrix))
    if r.figure and r.figure in figures:
        out.append("")
        out.append(f"![Figure {r.figure}]({figures[r.figure]})")
    out.append("")
    return out


def _epsilon_lines(c) -> list[str]:
    """The section on Theorem 4.2.2: the bound epsilon* and its constants."""
    out = ["## Theorem 4.2.2: epsilon*", ""]
    out.append("Composite Lyapunov function nu = (1 - d) V_s + d W with V_s = e'P_s e and W = z_f'P_f z_f "
               "(Kokotovic, Khalil & O'Reilly, ch. 7; Khalil, *Nonlinear Systems*, Thm 11.3). Along (2.11) in "
               "(e, z_f): dV_s/dt <= -alpha_1 psi^2 + beta_1 psi psi_f and dW/dt <= -(alpha_2/eps) psi_f^2 + "
               "beta_2 psi psi_f + gamma psi_f^2, so nu decreases for every eps < eps* below.")
    out.append("")
    out.append(r"$$ \epsilon^* = \frac{\alpha_1 \alpha_2}{\alpha_1 \gamma + \beta_1 \beta_2} $$")
    out.append("")
    for k, val in c.eps_constants.items():
        out.append(f"- {k} = {_fmt(val)}")
    out.append(f"- epsilon = {_fmt(c.eps)}, epsilon* = {_fmt(c.eps_star) if c.eps_star is not None else 'n/a'}"
               + ("" if c.eps_star is not None else " (on some axis alpha_1 <= 0: V_s is not a Lyapunov function of the "
                  "slow loop on D there, and the bound does not exist)"))
    out.append("")
    return out


def _spectra_table(spectra: dict) -> list[str]:
    """The section on closed-loop spectra: method note and one row per scenario and axis."""
    out = ["## Closed-loop spectra", ""]
    out.append("Jacobian of the generated loop at the equilibrium (CasADi AD). Method 1: 40-digit QR (mpmath) per axis; "
               "method 2: exact rational characteristic polynomial, Routh's array, abscissa by bisection. "
               "A verdict needs both to agree (to 1e-6) and the sign of max Re to survive relative perturbations "
               "of J's entries by 4 ulps (sensitivity); otherwise it is inconclusive. LAPACK (double, balanced) is shown only "
               "for contrast. Separation: coefficient mismatch of "
               "charpoly(J) = charpoly(state feedback) x charpoly(observer error) rebuilt in exact arithmetic; "
               "union: distance of the double-J eigenvalues from that union (the loop's sensitivity to the rounding of J).")
    out.append("")
    out.append("| scenario | axis | verdict | max Re (mp) [1/s] | max Re (Routh) [1/s] | Re>0 roots (Routh) | sensitivity [1/s] "
               "| LAPACK [1/s] | separation | union |")
    out.append("|---|---|---|---|---|---|---|---|---|---|")
    for sc, s in spectra.items():
        if isinstance(s, str):
            out.append(f"| {sc} | – | n/a: {s} | | | | | | | |")
            continue
        for a in s.axes:
            sep = "–" if a.separation is None else _fmt(a.separation)
            uni = "–" if a.union_mismatch is None else _fmt(a.union_mismatch)
            rh_n = "inconclusive" if a.unstable_routh is None else a.unstable_routh
            out.append(f"| {sc} | {a.axis} | {a.verdict} | {a.max_re_mp:.6g} | {a.max_re_routh:.6g} | {rh_n} | "
                       f"{a.sensitivity:.2g} | {a.max_re_lapack:.4g} | {sep} | {uni} |")
    out.append("")
    return out


def _spectrum_kind_table(spectra: dict) -> list[str]:
    """Each scenario's spectrum as a condition: kind, loop verdict, RK4 step and time-scale gaps."""
    sk, sr = C.SPECTRUM_KIND
    out = [f"Each scenario's spectrum is a condition of kind {sk} ({sr}); its id is "
           f"`{C.spectrum_id('SCENARIO')}`."]
    out.append("")
    out.append("| scenario | kind | loop | largest stable RK4 step [s] | time-scale gaps (ratios of consecutive |lambda| > 10) |")
    out.append("|---|---|---|---|---|")
    for sc, s in spectra.items():
        if isinstance(s, Spectrum):
            out.append(f"| {sc} | {sk} | {s.verdict} | {s.rk4_step:.4g} | "
                       f"{', '.join(f'{x:.3g}' for x in s.time_scales)} |")
        else:
            out.append(f"| {sc} | {sk} | n/a | | |")
    out.append("")
    return out


def report_text(v: Verification, figures: dict[str, str]) -> str:
    c = v.conditions
    out = [f"# afmgen verify: {v.model.name}", ""]
    out.append("Conventions, norms and the search method: `docs/verify.md`. psi(e) = ||W_e e||, "
               "psi_f(z_f) = ||W_z z_f||, W = diag(1 / half-widths of D).")
    out.append("")
    out.extend(_domain_lines(c.domain))
    out.extend(_conditions_table(c))
    for r in c.results:
        out.extend(_condition_lines(r, figures))
    out.extend(_epsilon_lines(c))
    out.extend(_spectra_table(v.spectra))
    out.extend(_spectrum_kind_table(v.spectra))
    out.append("```")
    out.append(table(v))
    out.append("```")
    return "\n".join(out) + "\n"


def as_json(v: Verification) -> dict:
    c = v.conditions
    return {
        "model": v.model.name,
        "passed": v.passed,
        "necessary_passed": v.necessary_passed,
        "failing": {C.NECESSARY: v.failing(C.NECESSARY), C.SUFFICIENT: v.failing(C.SUFFICIENT)},
        "kinds": {cid: {"kind": C.kind(cid)[0], "reason": C.kind(cid)[1]} for cid in v.ids()},
        "domain": {k: list(map(float, getattr(c.domain, k))) for k in ("e1", "e2", "z1", "z2")},
        "conditions": [{"id": r.id, "title": r.title, "kind": r.kind, "kind_reason": C.KIND[r.id][1],
                        "passed": r.passed, "constants": r.constants,
                        "worst": r.worst, "method": r.method, "detail": r.detail} for r in c.results],
        "epsilon": c.eps, "epsilon_star": c.eps_star, "epsilon_constants": c.eps_constants,
        "spectra": {sc: s if isinstance(s, str) else {
            "verdict": s.verdict, "rk4_step": s.rk4_step, "time_scales": s.time_scales,
            "axes": [{"axis": a.axis, "max_re_mp": a.max_re_mp, "max_re_routh": a.max_re_routh,
                      "unstable_routh": a.unstable_routh, "max_re_lapack": a.max_re_lapack,
                      "sensitivity": a.sensitivity, "verdict": a.verdict,
                      "separation": a.separation, "union_mismatch": a.union_mismatch,
                      "eig_re": [float(x.real) for x in a.eig], "eig_im": [float(x.imag) for x in a.eig]} for a in s.axes]}
            for sc, s in v.spectra.items()},
    }


# ---------------------------------------------------------------------------------------
# figures


def _symlog_threshold(values) -> float:
    """The linear range of the figures' symlog axis: a power of ten near 1e-6 of the
    largest |value|, so that the ticks next to 0 are +-the threshold, a decade or more
    from 0 on screen, and never crowd it."""
    top = float(np.nanmax(np.abs(values))) if np.any(np.isfinite(values)) else 1.0
    return float(10.0 ** np.ceil(np.log10(max(top * 1e-6, 1e-30))))


def _symlog_axis(ax, values) -> float:
    """Give ``ax`` the figures' symlog y scale for ``values``: linear within the threshold
    of :func:`_symlog_threshold`, major ticks at 0 and at whole decades beyond it (at most
    about 10); returns the threshold."""
    from matplotlib.ticker import SymmetricalLogLocator  # noqa: PLC0415

    lin = _symlog_threshold(values)
    ax.set_yscale("symlog", linthresh=lin, linscale=1.0)
    loc = SymmetricalLogLocator(linthresh=lin, base=10.0)
    loc.set_params(numticks=10)
    ax.yaxis.set_major_locator(loc)
    return lin


def _figure(r: C.Result, ats: list[C.AxisTerms], path: Path, model: ModelFile | None = None) -> None:
    """The condition's middle term and its bounds along the segment through the worst
    point of its first constant (the thesis plots one line of e)."""
    b0 = r.bounds[0]
    w = r.worst[b0.name]
    at = ats[C.AXES.index(w["axis"])]
    e1w, e2w = w["e_1 [m]"], w["e_2 [m/s]"]
    th = 0.0
    if "z_f1 [N]" in w:
        th = float(np.arctan2(w["z_f2 [N/s]"] / at.widths[3], w["z_f1 [N]"] / at.widths[2]))
    s = np.linspace(-1, 1, 401)
    scale = 1 / max(abs(e1w) / at.widths[0], abs(e2w) / at.widths[1], 1e-300)  # reach the edge of D
    e1, e2, tt = s * e1w * scale, s * e2w * scale, np.full_like(s, th)
    fig, ax = plt.subplots(figsize=(8.5, 4.2), constrained_layout=True)
    num = C.numeric(C.bound_term(b0.num, at), at)(e1, e2, tt)
    ax.plot(s, num, "k", lw=2, label=f"{b0.num} (the condition's term)")
    for b in r.bounds:
        br = r.found[b.name]
        den = C.numeric(C.bound_term(b.den, at), at)(e1, e2, tt)
        if b.num != b0.num:
            ax.plot(s, C.numeric(C.bound_term(b.num, at), at)(e1, e2, tt), lw=1.5, label=b.num)
        ax.plot(s, br.value * den, "--", label=f"{'-' if b.flip else ''}{b.name} x {b.den}")
    lin = _symlog_axis(ax, num)
    ax.set_xlabel(f"s: e = s e_edge, e_edge = ({e1w * scale:.3g} m, {e2w * scale:.3g} m/s), axis {w['axis']}")
    ax.set_ylabel(f"{b0.num} and its bounds [SI]\n(symlog, linear for |y| < {lin:g})")
    tag = "" if model is None else f"\nmodel {model.name} (sha256 {model.sha256[:12]})"
    ax.set_title(f"Fig. {r.figure}: {r.id} {'holds' if r.passed else 'FAILS'} on this line{tag}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _clean(x):
    """JSON without NaN: non-finite numbers become null."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write(v: Verification, out: Path) -> Path:
    """Figures, verify.json and report.md into ``out``. Everything is written into a
    scratch folder beside it first and moved in only when complete (report.md last), so
    a failure leaves the previous set untouched."""
    out.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}-"))
    try:
        figs: dict[str, str] = {}
        ats = v.conditions.terms
        if ats is not None:
            for r in v.conditions.results:
                if r.figure and r.bounds:
                    name = f"fig_{r.figure.replace('.', '_')}.png"
                    _figure(r, ats, scratch / name, model=v.model)
                    figs[r.figure] = name
        (scratch / "verify.json").write_text(json.dumps(_clean(as_json(v)), indent=1, allow_nan=False) + "\n")
        (scratch / "report.md").write_text(report_text(v, figs))
        out.mkdir(exist_ok=True)
        for f in sorted(scratch.iterdir(), key=lambda p: p.name == "report.md"):
            os.chmod(f, 0o644)
            os.replace(f, out / f.name)
    finally:
        for f in scratch.glob("*"):
            f.unlink()
        scratch.rmdir()
    return out / "report.md"
