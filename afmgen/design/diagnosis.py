"""Why a scenario's loop is unstable, in numbers a user can act on.

:mod:`afmgen.design.safety` finds *that* a design is unsafe (the continuous loop's
spectral abscissa >= 0, or the firmware's sampled loop's spectral radius >= 1); this
module says *why*, for the refusal's message: the growing mode (axis, frequency, rate)
and the cause that a second computation confirms, with the model-file key to turn.

  * the amplifier's lag (``[amplifier] bandwidth``): the laws are designed on (2.2),
    which has no amplifier. The loop is analysed again without the lag (continuous: the
    amplifier's output equal to the command, its rows of J eliminated; sampled: the plant
    without the amplifier's state). Stable without it: the lag is the cause, and the
    smallest bandwidth that is stable (the amplifier's rows of J scaled) is searched.
  * otherwise the scenario's own law: a composite design (linear, nonlinear) is stable
    for epsilon below epsilon* of Theorem 4.2.2, a sufficient bound that ``afmgen
    verify`` computes (the thesis model itself is above it, so it is pointed to, not
    blamed).
  * the sampled loop of a discrete-time LQR (``[firmware] law = "dlqr"``): it is designed
    without the tip force (F_ts = 0); stable without the force's slope f_ts'(0), the
    slope is the cause. A cantilever resonance above the Nyquist frequency and near a
    multiple of it is named too (there the sampled plant loses the mode).
  * an observer loop: its firmware runs at ``eps_h_scale`` times the thesis' eps_h.

Every number here is a diagnosis, never part of a design: nothing of it enters
generated code.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

_AXES = "xyz"
BANDWIDTH_SCALE_MAX = 1e6  # the smallest stable bandwidth is searched up to this multiple of the model's


def _hz(f: float) -> str:
    for unit, s in (("MHz", 1e6), ("kHz", 1e3)):
        if f >= s:
            return f"{f / s:.3g} {unit}"
    return f"{f:.3g} Hz"


def _per_axis(v, fmt: str = "g") -> str:
    """One value when the axes agree, else x, y, z."""
    vals = [format(float(b), fmt) for b in v]
    return vals[0] if len(set(vals)) == 1 else ", ".join(vals)


def mode_text(axis: int | None, lam: complex) -> str:
    """'a mode of 3.2 kHz on z' / 'a real mode on z' for a continuous eigenvalue [1/s]."""
    where = f" on {_AXES[axis]}" if axis is not None else ""
    f = abs(lam.imag) / (2 * math.pi)
    return f"its growing mode: {_hz(f)}{where}" if f > 1e-9 * abs(lam.real) else f"its growing mode: real{where}"


def continuous_mode(J: np.ndarray) -> tuple[int | None, complex]:
    """(axis or None when the axes are coupled, eigenvalue) of the largest real part."""
    from afmgen.design.stability import eigenvalues  # noqa: PLC0415  (mpmath)

    blocks = eigenvalues(J)
    a = max(range(len(blocks)), key=lambda i: blocks[i].real.max())
    lam = complex(blocks[a][np.argmax(blocks[a].real)])
    return (a if len(blocks) == 3 else None), lam


def _abscissa(J: np.ndarray) -> float:
    from afmgen.design.stability import eigenvalues  # noqa: PLC0415

    return max(float(ev.real.max()) for ev in eigenvalues(J))


def _amp_rows(desc) -> list[int]:
    from afmgen.modelfile.facts import N_X  # noqa: PLC0415

    lp = desc.loop
    return list(range(N_X + lp.n_o, N_X + lp.n_o + lp.n_a))


def without_amplifier(J: np.ndarray, rows: list[int]) -> np.ndarray:
    """J with the amplifier's lag removed: u_a = the command. Its rows read
    du_a/dt = w_a (u_cmd(w) - u_a) with u_cmd independent of u_a, so
    u_cmd = u_a + (row)/w_a and the other states see u_cmd through their u_a columns."""
    keep = [i for i in range(J.shape[0]) if i not in rows]
    w = -np.diag(J[np.ix_(rows, rows)])  # w_a per axis (J[a, a] = -w_a)
    G = J[np.ix_(rows, keep)] / w[:, None]  # d u_cmd / d w_keep
    return J[np.ix_(keep, keep)] + J[np.ix_(keep, rows)] @ G


def _scaled(J: np.ndarray, rows: list[int], s: float) -> np.ndarray:
    Js = J.copy()
    Js[rows, :] *= s
    return Js


def smallest_stable_scale(J: np.ndarray, rows: list[int], s_max: float = BANDWIDTH_SCALE_MAX) -> float | None:
    """The smallest factor s >= 1 on the amplifier bandwidth (its rows of J) for which the
    loop is stable, to 2 %; None if it is not stable up to s_max."""
    lo, hi = 1.0, None
    s = 10.0
    while s <= s_max:
        if _abscissa(_scaled(J, rows, s)) < 0:
            hi = s
            break
        lo, s = s, s * 10
    if hi is None:
        return None
    while hi / lo > 1.02:
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if _abscissa(_scaled(J, rows, mid)) < 0 else (mid, hi)
    return hi


def amplifier_cause(desc) -> str:
    """The continuous loop without the amplifier's lag: '' unless that loop is stable."""
    amp = desc.model.amplifier
    if not amp.dynamic:
        return ""
    J, rows = desc.loop.J, _amp_rows(desc)
    if _abscissa(without_amplifier(J, rows)) >= 0:
        return ""
    bw = _per_axis(amp.bandwidth)
    s = smallest_stable_scale(J, rows)
    fix = (f"it is stable from {s:.3g} times that bandwidth (amplifier.bandwidth >= "
           f"{_per_axis([b * s for b in amp.bandwidth], '.3g')} Hz)") if s else (
        f"only a bandwidth above {BANDWIDTH_SCALE_MAX:g} times this one could make this law stable")
    return (f"the amplifier's lag is the cause (amplifier.bandwidth = {bw} Hz; the law is designed without it, and "
            f"the loop without the lag is stable); {fix}")


def observer_cause(desc) -> str:
    """An output-feedback loop whose state-feedback loop (a scenario of the same
    controller without observer) is stable: the observer is the cause."""
    sc = desc.scenario
    if sc.observer is None:
        return ""
    from afmgen.design.description import describe  # noqa: PLC0415

    siblings = [n for n, o in desc.model.scenarios.items() if o.controller == sc.controller and o.observer is None]
    if not siblings or _abscissa(describe(desc.model, siblings[0]).loop.J) >= 0:
        return ""
    return (f"the observer is the cause: the state-feedback loop of the same law ({siblings[0]}) is stable; "
            f"see [observer.{sc.observer}] (eps_h, literal)")


def design_cause(desc) -> str:
    """What the scenario's own law assumes, for a loop no other cause explains."""
    law = desc.scenario.controller
    if law in ("linear", "nonlinear"):
        return (f"the composite design of [controller.{law}] does not stabilise this plant at plant.epsilon = "
                f"{desc.model.plant.epsilon:g}: its stability argument (Theorem 4.2.2) holds for epsilon below "
                "epsilon*, a sufficient bound that afmgen verify computes; change the plant's cantilever "
                "(plant.k_t_star) or the weights of [controller." + law + "]")
    if law in desc.model.weights:
        return f"the gains of [controller.{law}] do not stabilise this plant"
    return "the design does not stabilise this plant"


def continuous_reason(desc, abscissa: float) -> str:
    """The refusal of an unstable continuous loop: its numbers, its cause, what to turn."""
    axis, lam = continuous_mode(desc.loop.J)
    head = f"the continuous closed loop is unstable (spectral abscissa {abscissa:.4g} 1/s; {mode_text(axis, lam)})"
    return f"{head}; " + (amplifier_cause(desc) or observer_cause(desc) or design_cause(desc))


def radius_text(r: float) -> str:
    """A spectral radius with the digits that decide it: '1 + 3.2e-06' near 1."""
    if abs(r - 1) < 1e-3:
        d = r - 1
        return f"1 {'+' if d >= 0 else '-'} {abs(d):.2g}"
    return f"{r:.4g}"


def _aliasing(desc, Ts: float, axis: int) -> str:
    ax = desc.axes[axis]
    f_t = math.sqrt(ax.k_t / ax.m_t) / (2 * math.pi)  # the cantilever's resonance [Hz]
    ratio = f_t * Ts
    if ratio <= 0.5:
        return ""
    near = round(2 * ratio) / 2
    if abs(ratio - near) > 0.05:
        return ""
    return (f"the cantilever's resonance {_hz(f_t)} on {_AXES[axis]} is above the Nyquist frequency "
            f"{_hz(0.5 / Ts)} and f_t Ts = {ratio:.3f} is near {near:g}, where the sampled plant can neither see nor "
            "damp it (choose firmware.Ts with f_t Ts away from multiples of 1/2)")


def sampled_reason(desc, Ts: float, radius: float, bound: Callable[[], str]) -> str:
    """The refusal of an unstable sampled loop at Ts [s]: its numbers, its cause, what to
    turn. ``bound()`` gives the largest-stable-Ts clause (only for the continuous law)."""
    from afmgen.design.firmware import dominant_mode, spectral_radius  # noqa: PLC0415

    axis, mu, _ = dominant_mode(desc, Ts)
    angle = abs(math.atan2(mu.imag, mu.real))
    mode = "real" if angle < 1e-9 else f"{_hz(angle / (2 * math.pi * Ts))} (aliased)"
    head = (f"the sampled loop at Ts = {Ts:g} s is unstable (spectral radius {radius_text(radius)}; its growing mode: "
            f"{mode} on {_AXES[axis]})")
    fw = desc.model.firmware
    causes = []
    if desc.model.amplifier.dynamic and spectral_radius(desc, Ts, amplifier=False) < 1:
        causes.append(f"the amplifier's lag is the cause (amplifier.bandwidth = {_per_axis(desc.model.amplifier.bandwidth)} "
                      "Hz; the loop without it is stable at this Ts: raise amplifier.bandwidth)")
    if fw.law == "dlqr":
        if spectral_radius(desc, Ts, force=False) < 1:
            causes.append("the discrete-time LQR is designed without the tip force (F_ts = 0) and its loop is stable "
                          "without it: the force's slope f_ts'(0) destabilises it")
        alias = _aliasing(desc, Ts, axis)
        if alias:
            causes.append(alias)
    else:
        causes.append(f"the continuous law sampled at Ts: {bound()} (or firmware.law = \"dlqr\", a law designed at Ts)")
    if desc.firmware.maps.observer:
        causes.append(f"the firmware observer runs at firmware.eps_h_scale = {fw.eps_h_scale:g} times the thesis' eps_h "
                      "(a larger scale slows the observer: a knob to try)")
    return f"{head}; " + "; ".join(causes)
