"""The report's imaging section: frames of the thesis' controllers over a step, a lattice
and a two-material sample in both modes, their metrics, the fastest line rate that keeps
the RMS height error under 10 pm, and whether the observer loops, which estimate the
force, withstand a change of the Hamaker constants better than the laws that assume (2.4).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from afmgen.errors import AfmgenError
from afmgen.imaging import build, scan
from afmgen.imaging.export import picture
from afmgen.physics.model import axes_from_model
from afmgen.modelfile.types import ModelFile

RMS_LIMIT = 1e-11  # m: the line-rate search keeps the RMS height error below it
SF_DT = 1e-8  # s: the state-feedback frames' rk4 step (stable to 3.3e-8 s); observers keep their default (etd3)


def _samples(quick: bool) -> dict:
    pts = 161 if quick else 321
    return {
        "step": (build("step", {"size": (6.4e-8, 2.4e-8), "points": (pts, 61)}), (6e-8, 2e-8)),
        "lattice": (build("lattice", {"size": (4.4e-8, 2.4e-8), "points": (221, 121), "period": 5e-9, "amplitude": 1e-10}),
                    (4e-8, 2e-8)),
        "domains": (build("domains", {"size": (4.4e-8, 2.4e-8), "points": (111, 61), "a_A": 1.5}), (4e-8, 2e-8)),
    }


def _frame(model, scenario, sample, size, pixels, rate, mode):
    if model.scenarios[scenario].observer is None:  # rk4 at SF_DT: 2-3 times faster than etd3 on these frames
        return scan(model, scenario, sample, size, pixels, rate, mode, dt=SF_DT, integrator="rk4")
    return scan(model, scenario, sample, size, pixels, rate, mode)


def max_line_rate(model: ModelFile, scenario: str, sample, size, pixels, mode: str,
                  bounds: tuple[float, float] = (10.0, 2e4), iterations: int = 5) -> float | None:
    """The largest line rate [Hz] in ``bounds`` = (lo, hi) at which the frame's RMS height error
    stays below RMS_LIMIT, by bisection in log rate (None if even ``lo`` fails). A frame's
    simulated time is its lines over the rate, so the search scans two lines."""
    lo, hi = bounds
    pixels = (pixels[0], 2)
    def ok(rate):
        try:
            return _frame(model, scenario, sample, size, pixels, rate, mode).metrics["rms_height_error"] < RMS_LIMIT
        except AfmgenError:
            return False

    if ok(hi):  # the cheap end first: a frame's time falls with the rate
        return hi
    if not ok(lo):
        return None
    for _ in range(iterations):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _frame_job(job):
    """(key, Frame or None, error message): one frame of the section, in a worker process."""
    model, sc, name, sample, size, pixels, rate, mode = job
    try:
        return (sc, name, mode), _frame(model, sc, sample, size, pixels, rate, mode), ""
    except AfmgenError as exc:
        return (sc, name, mode), None, str(exc)


def _rate_job(job):
    model, sc, sample, size, pixels, mode = job
    return (sc, mode), max_line_rate(model, sc, sample, size, pixels, mode)


def _in_parallel(fn, jobs: list) -> list:
    """fn over jobs on every core (independent runs; results in the jobs' order)."""
    with ProcessPoolExecutor(max_workers=min(len(jobs), os.cpu_count() or 1) or 1) as pool:
        return list(pool.map(fn, jobs))


def _frame_jobs(model: ModelFile, scenarios: list[str], samples: dict, pixels, rate: float, quick: bool) -> list:
    """The section's frames to scan: every scenario, sample and mode (no lattice for observers or when quick)."""
    jobs = []
    for sc in scenarios:
        observer = model.scenarios[sc].observer is not None
        for name, (sample, size) in samples.items():
            if (quick or observer) and name == "lattice":
                continue
            for mode in ("gap", "force"):  # the observer loops cost more per pixel: smaller frames
                jobs.append((model, sc, name, sample, size, (16, 2) if observer else pixels, rate, mode))
    return jobs


def _scan_frames(jobs: list) -> tuple[list, dict]:
    """The frames scanned in parallel: table rows (with metrics or the error) and the frames that ran."""
    rows, frames = [], {}
    for (sc, name, mode), f, err in _in_parallel(_frame_job, jobs):
        if f is None:
            rows.append((sc, name, mode, {}, err))
        else:
            frames[(sc, name, mode)] = f
            rows.append((sc, name, mode, f.metrics, ""))
    return rows, frames


def _metrics_row(sc: str, name: str, mode: str, m: dict, note: str) -> str:
    """One row of the frames' metrics table."""
    if not m:
        return f"| {sc} | {name} | {mode} | – | – | – | – | {note} |"
    step = f"{m['step_height'] * 1e9:.4f}" if "step_height" in m else "–"
    xt = (f"{m['material_crosstalk'] * 1e12:.3g} / {m['material_crosstalk_z_piezo'] * 1e12:.3g}"
          if "material_crosstalk" in m else "–")
    return (f"| {sc} | {name} | {mode} | {m['rms_height_error'] * 1e12:.3g} | {m['trace_retrace_rms'] * 1e12:.3g} | "
            f"{step} | {xt} | |")


def _metrics_table(pixels, rate: float, rows: list) -> list[str]:
    """The section's heading, what the frames are, and their metrics table."""
    L = ["", "## Imaging", "",
         f"Frames of {pixels[0]} x {pixels[1]} pixels at {rate:g} lines/s over a 0.335 nm step (60 x 20 nm), a 5 nm "
         "square lattice of 100 pm (40 x 20 nm) and a flat sample whose right half has 1.5 x A_H (40 x 20 nm), in gap "
         f"mode (z follows the surface, an ideal gap sensor) and force mode (a PI loop on the measured or estimated "
         f"force, `[scan]`). State feedback steps with rk4 at {SF_DT:g} s; the observer loops run their default "
         "(etd3, error-controlled, its largest step half a pixel) and scan 16 x 2 pixels, without the lattice. "
         "The image is the z reference; the z-piezo position is in the crosstalk column too (docs/imaging.md).", "",
         "| scenario | sample | mode | RMS height error [pm] | trace-retrace RMS [pm] | step height [nm] | "
         "crosstalk image / z-piezo [pm] | note |", "|---|---|---|---|---|---|---|---|"]
    L += [_metrics_row(*row) for row in rows]
    return L


def _equilibrium_shift(model: ModelFile) -> float:
    """z_b(1.5 A_H) − z_b(A_H) [m]: how far the local force equilibrium moves on the second material."""
    tip = axes_from_model(model.plant)[1]
    return (tip.R_H / (30 * 1.5 * tip.A_H)) ** (1 / 6) - tip.z_b


def _hamaker_answer(model: ModelFile, verdict: list) -> list[str]:
    """Whether the observer loops' gap-mode z-piezo responds less to the Hamaker change than the laws'."""
    sf = [v for v in verdict if model.scenarios[v[0]].observer is None]
    of = [v for v in verdict if model.scenarios[v[0]].observer is not None]
    if not (sf and of):
        return []
    best_sf, best_of = min(v[1] for v in sf), min(v[1] for v in of)
    answer = ("yes" if best_of < best_sf else "no")
    return ["", f"Do the observer loops withstand the Hamaker change better? **{answer}**: in gap mode the "
            f"smallest z-piezo response of the observer loops is {best_of * 1e12:.3g} pm against "
            f"{best_sf * 1e12:.3g} pm for the laws that assume (2.4). In force mode every loop images the "
            "change of the equilibrium itself, as an instrument must; it is the physics, not a control error."]


def _hamaker_lines(model: ModelFile, scenarios: list[str], frames: dict) -> list[str]:
    """The observers against the laws on the two-material sample, with the closed-form equilibrium shift."""
    # the observers against the laws: the force mode's image should move by the change of z_b
    # (the physics), the gap mode's z-piezo not at all (the loop's rejection of the unknown force)
    dz = _equilibrium_shift(model)
    L = ["", f"The local force equilibrium moves by z_b(1.5 A_H) − z_b(A_H) = {dz * 1e12:.4g} pm (closed form).", ""]
    verdict = []
    for sc in scenarios:
        g, f = frames.get((sc, "domains", "gap")), frames.get((sc, "domains", "force"))
        if g and f:
            verdict.append((sc, abs(g.metrics["material_crosstalk_z_piezo"]), f.metrics["material_crosstalk"]))
    if verdict:
        L.append("| scenario | observer | gap-mode z-piezo response to 1.5 x A_H [pm] | force-mode image step [pm] "
                 "(closed form " + f"{dz * 1e12:.4g}) |")
        L.append("|---|---|---|---|")
        for sc, zp, fm in verdict:
            L.append(f"| {sc} | {model.scenarios[sc].observer or 'none (assumes (2.4))'} | {zp * 1e12:.3g} | {fm * 1e12:.4g} |")
        L += _hamaker_answer(model, verdict)
    return L


def _line_rate_lines(model: ModelFile, scenarios: list[str], samples: dict, pixels) -> list[str]:
    """The fastest line rate on the step per state-feedback scenario and mode (observers not searched)."""
    step_sample, size = samples["step"]
    L = ["", f"Fastest line rate keeping the RMS height error under {RMS_LIMIT * 1e12:g} pm on the step "
         f"({pixels[0]} x 2 px, bisection in log rate between 10 Hz and 20 kHz, five halvings: a factor of 1.27; – : not even at 10 Hz):", "",
         "| scenario | gap mode [Hz] | force mode [Hz] |", "|---|---|---|"]
    searched = [sc for sc in scenarios if model.scenarios[sc].observer is None]
    rates = dict(_in_parallel(_rate_job, [(model, sc, step_sample, size, pixels, m)
                                          for sc in searched for m in ("gap", "force")])) if searched else {}
    for sc in scenarios:
        if sc not in searched:
            L.append(f"| {sc} | not searched | not searched |")
            continue
        r = [rates[(sc, m)] for m in ("gap", "force")]
        L.append(f"| {sc} | {'–' if r[0] is None else f'{r[0]:.3g}'} | {'–' if r[1] is None else f'{r[1]:.3g}'} |")
    L += ["", "The observer loops were not searched: each of their frames costs several seconds, and the "
          "search runs seven."]
    return L


def _images(frames: dict, fig_dir: Path) -> list[str]:
    """The chosen frames written as pictures into ``fig_dir``, as Markdown image links."""
    imgs = []
    for key in (("nonlinear", "step", "gap"), ("nonlinear", "step", "force"), ("nonlinear", "domains", "force"),
                ("combined-hgo", "domains", "gap"), ("nonlinear", "lattice", "gap")):
        f = frames.get(key)
        if f is not None:
            path = picture(f, fig_dir / f"scan_{'_'.join(key)}.png")
            imgs.append(f"![{' '.join(key)}](figures/{path.name})")
    return imgs


def section(model: ModelFile, out: Path, quick: bool = False) -> str:
    """The Markdown section, with its images written into ``out``/figures."""
    if model.scan is None:
        return ""
    fig_dir = out / "figures"
    scenarios = [s for s in (("nonlinear", "combined-hgo") if quick else tuple(model.scenarios)) if s in model.scenarios]
    samples = _samples(quick)
    pixels, rate = ((16, 2), 50.0) if quick else ((32, 4), 50.0)
    rows, frames = _scan_frames(_frame_jobs(model, scenarios, samples, pixels, rate, quick))
    L = _metrics_table(pixels, rate, rows)
    L += _hamaker_lines(model, scenarios, frames)
    # fastest line rate, state feedback (an observer frame costs several seconds)
    if not quick:
        L += _line_rate_lines(model, scenarios, samples, pixels)
    L += ["", *_images(frames, fig_dir), ""]
    return "\n".join(L) + "\n"
