"""Reporting: the text summary of a run (what ``afmgen simulate`` prints) and the
tracking error of a raster run per line."""

from __future__ import annotations

import numpy as np

from afmgen.run.result import Result

TURNAROUND = 0.05  # fraction of the line period left out on each side of a raster event (summary)


def line_tracking(result: Result, turnaround: float = TURNAROUND) -> list[dict]:
    """Tracking error of a raster run per line: for line n (t in [n T, (n+1) T), T the
    line period, where y* is constant) the RMS and the max of |e_1| on x and y [m] over
    its samples away from the turnarounds.

    A turnaround is the part of the line within ``turnaround`` * T (5 % by default, on
    either side) of an event of the reference: a y step (at n T, and the start of the
    run), or a reversal of the x triangle (at (n + 1/4) T, x* = A, and (n + 3/4) T,
    x* = -A). With the default 30 % of each line is left out: 5 % after its y step, 10 %
    around each reversal, 5 % before the next step. The thesis gives no scan, so this is
    afmgen's choice: it drops the transients the reference's corners and steps excite and
    keeps the part of the line an image would use. Every complete line is listed (the
    last one too when the run ends on a line boundary), or the recorded part of the first
    line when none is complete. Each entry: ``line`` (0-based), ``t0``, ``t1`` [s] (for
    an incomplete line ``t1`` is the last row's time), ``complete``, ``samples`` (kept),
    ``rms`` and ``max`` ([x, y], m; NaN when no sample is kept)."""
    T = result.meta["reference_parameters"]["line_period"]
    s = result.t / T
    line = np.floor(s)
    phase = s - line
    away = np.min(np.abs(phase[:, None] - np.array([0.0, 0.25, 0.75, 1.0])[None, :]), axis=1) >= turnaround
    n_complete = int(np.floor(s[-1] * (1 + 1e-12))) if len(s) else 0
    out = []
    for n in range(n_complete) if n_complete else range(1 if len(s) else 0):
        k = (line == n) & away
        e = np.abs(result.e_1[k, 0:2])
        rms = np.sqrt(np.mean(e**2, axis=0)) if k.any() else np.full(2, np.nan)
        mx = np.max(e, axis=0) if k.any() else np.full(2, np.nan)
        t1 = (n + 1) * T if n < n_complete else float(result.t[-1])
        out.append(dict(line=n, t0=n * T, t1=t1, complete=n < n_complete, samples=int(k.sum()),
                        rms=rms.tolist(), max=mx.tolist()))
    return out


def _after(delay: float, result: Result) -> str:
    return "at" if delay < 0.5 * result.meta["dt"] else f"{delay:.3g} s after"


def _final_at_event(result: Result, turnaround: float = TURNAROUND) -> dict[int, str]:
    """{axis: note} for the axes whose final |e_1| falls in a turnaround of the raster
    reference (the last row within ``turnaround`` line periods after a y step or an x
    reversal): that value is the reference's step, not a steady-state error."""
    meta = result.meta["reference_parameters"]
    T, step = meta["line_period"], meta["line_step_y"]
    t_last = result.t[-1]
    s = t_last / T
    line = np.floor(s)
    phase = s - line
    notes = {}
    if step != 0 and line >= 1 and phase < turnaround:
        t_ev = line * T
        before = result.t < t_ev
        prev = f"; |e1| y at the last row before it {abs(result.e_1[before, 1][-1]):.4e} m" if before.any() else ""
        notes[1] = (f"the final row (t = {t_last:g} s) is {_after(t_last - t_ev, result)} a y step of the raster "
                    f"reference (y* stepped by {step:g} m at t = {t_ev:g} s): final |e1| y is that step landing, not a "
                    f"steady-state error{prev}")
    if meta["amplitude_x"] != 0:
        for ev, where in ((0.25, "+A"), (0.75, "-A")):
            if 0 <= phase - ev < turnaround:
                t_ev = (line + ev) * T
                notes[0] = (f"the final row (t = {t_last:g} s) is {_after(t_last - t_ev, result)} a reversal of the x "
                            f"triangle (at x* = {where}, t = {t_ev:g} s): final |e1| x is in the turnaround")
    return notes


def summary(result: Result) -> str:
    """Short text summary: final and peak tip errors per axis, peak |u| (peaks over every
    step, meta ``peak_abs_e1``/``peak_abs_u``, not only the recorded rows), speed; for a
    raster run also the tracking error over the scan (:func:`line_tracking`: RMS and max
    of |e_1| on x and y per line, turnarounds excluded) for the last line and as a range
    over the lines, and a note when the final row sits at a step of the reference (a y
    step landing at t_end is the step's own error, not a steady-state one). The speed is
    that of the steps alone: the build (compiling or loading the loop) is timed apart."""
    e1 = result.e1
    meta = result.meta
    lines = [f"scenario {meta['scenario']} ({meta['controller']}), reference {meta['reference']}, "
             f"{meta['integrator']} dt = {meta['dt']:g} s, t_end = {meta['t_end']:g} s"]
    smp = meta.get("sampled")
    if smp:
        noise = ", ".join(f"{k} {v:g}" for k, v in smp["noise_std"].items()) or "none"
        adc = f"{smp['adc']['bits']} bits over +-{smp['adc']['range']:g} m" if smp["adc"] else "none"
        lines.append(f"sampled: firmware controller ({smp['precision']}, law {smp['law']}) at Ts = {smp['Ts']:g} s, "
                     f"zero-order hold, delay {smp['delay_samples']} samples, noise std [{noise}], ADC {adc}, "
                     f"seed {smp['seed']}")
    raster = meta.get("reference") == "raster" and "reference_parameters" in meta and len(result.t) > 0
    notes = _final_at_event(result) if raster else {}
    lines.append("axis   final |e1| [m]   peak |e1| [m]   peak |u| [V]")
    # peaks over every step (meta, from the C loop), else over the rows (a Result built elsewhere)
    pe1 = meta.get("peak_abs_e1") or np.max(np.abs(e1), axis=0)
    pu = meta.get("peak_abs_u") or np.max(np.abs(result.u), axis=0)
    for i, a in enumerate("xyz"):
        mark = "*" if i in notes else " "
        lines.append(f"  {a}    {abs(e1[-1, i]):12.4e}{mark}   {pe1[i]:12.4e}   {pu[i]:12.4e}")
    for i in sorted(notes):
        lines.append(f"* {'xyz'[i]}: {notes[i]}")
    if raster:
        lines += _tracking_lines(line_tracking(result), meta["reference_parameters"]["line_period"])
    rate = result.steps / result.run_s if result.run_s > 0 else float("inf")  # the steps alone, not the build
    if smp:
        counts = ", ".join(f"{k} {v}" for k, v in smp["ctrl_status_counts"].items() if v)
        lines.append(f"controller saturation |u| <= [{', '.join(f'{v:.4g}' for v in meta['u_max'])}] V; "
                     f"step status counts: {counts}")
    elif meta.get("observer"):
        u_max = ", ".join(f"{v:.4g}" for v in meta["u_max"])
        line = f"observer {meta['observer']}, saturation |u| <= [{u_max}] V"
        if "saturated_steps" in meta:
            frac = ", ".join(f"{v:.3g}" for v in meta["saturated_fraction"])
            line += f", saturated steps [{', '.join(str(n) for n in meta['saturated_steps'])}] (fraction [{frac}])"
        lines.append(line)
    if "amplifier" in meta:
        amp = meta["amplifier"]
        text = ", ".join("inf" if not np.isfinite(v) else f"{v:.4g}" for v in amp["u_max"])
        line = f"amplifier |u| <= [{text}] V"
        if amp.get("bandwidth"):
            line += f", bandwidth [{', '.join(f'{v:.4g}' for v in amp['bandwidth'])}] Hz"
        if amp.get("slew_rate"):
            line += f", slew rate [{', '.join(f'{v:.4g}' for v in amp['slew_rate'])}] V/s"
        frac = ", ".join(f"{v:.3g}" for v in meta["amplifier_saturated_fraction"])
        line += f"; command beyond range on [{', '.join(str(n) for n in meta['amplifier_saturated_steps'])}] steps " \
                f"(fraction [{frac}])"
        if amp.get("slew_rate"):
            line += f", slew-limited on [{', '.join(str(n) for n in meta['slew_limited_steps'])}]"
        lines.append(line)
    for flag in meta.get("flags", []):
        lines.append(f"FLAGGED {flag}")
    if not smp:
        lines.append(f"largest stable step of {meta['integrator']}: {meta['largest_stable_step']:.4g} s")
    what = "samples" if smp else "steps"
    lines.append(f"{what} {result.steps}, rows {len(result.t)}, build {result.build_s:.3f} s, run {result.run_s:.3f} s, "
                 f"{rate:.3e} {what}/s (of the run)")
    return "\n".join(lines)


def _span(values: list[float]) -> str:
    v = [x for x in values if np.isfinite(x)]
    return f"{min(v):.4e} .. {max(v):.4e}" if v else "n/a"


def _tracking_lines(per_line: list[dict], T: float) -> list[str]:
    out = [f"raster tracking |e1| per line of {T:g} s, turnarounds excluded (samples within {TURNAROUND:.0%} of the "
           f"line period of a y step or an x reversal):"]
    if not per_line:
        return out
    last, n = per_line[-1], len(per_line)
    head = "axis   RMS last line [m]   max last line [m]"
    out.append(head + (f"   RMS lines 1-{n} [m]          max lines 1-{n} [m]" if n > 1 else ""))
    for i, a in enumerate("xy"):
        row = f"  {a}       {last['rms'][i]:11.4e}         {last['max'][i]:11.4e}"
        if n > 1:
            row += f"     {_span([r['rms'][i] for r in per_line])}   {_span([r['max'][i] for r in per_line])}"
        out.append(row)
    what = f"line {last['line'] + 1} of {n}" if last["complete"] else "line 1, incomplete"
    out.append(f"(last line: {what}, t = {last['t0']:g} .. {last['t1']:g} s)")
    return out
