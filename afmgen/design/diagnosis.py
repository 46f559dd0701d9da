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
  * otherwise the scenario's own law and its weights. For a composite design (linear,
    nonlinear) ``afmgen verify``'s epsilon* of Theorem 4.2.2 is pointed to, not named as
    the cause: it is a sufficient bound, and the thesis model itself (stable) is above it.
  * the sampled loop of a discrete-time LQR (``[firmware] law = "dlqr"``): it is designed
    without the tip force (F_ts = 0); stable without the force's slope f_ts'(0), the
    slope is the cause.
  * a cantilever resonance above the Nyquist frequency and near a multiple of it, for
    any law: there the sampled plant loses the mode.
  * an observer loop's firmware runs at ``eps_h_scale`` times the thesis' eps_h: for the
    dlqr law, larger scales are tried and the smallest that is stable is named.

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
    for unit, s in (("GHz", 1e9), ("MHz", 1e6), ("kHz", 1e3)):
        if f >= s:
            return f"{f / s:.3g} {unit}"
    return f"{f:.3g} Hz"


def _per_axis(v, fmt: str = "g") -> str:
    """One value when the axes agree, else x, y, z."""
    vals = [format(float(b), fmt) for b in v]
    return vals[0] if len(set(vals)) == 1 else ", ".join(vals)


def _on(axes: list[int]) -> str:
    return f" on {' and '.join(_AXES[a] for a in axes)}" if axes else ""


def mode_text(axes: list[int], lam: complex) -> str:
    """'its growing mode: 3.2 kHz on z' / '...: real on x and y' for a continuous
    eigenvalue [1/s] (axes: where it grows; empty when the axes are coupled)."""
    where = _on(axes)
    f = abs(lam.imag) / (2 * math.pi)
    return f"its growing mode: {_hz(f)}{where}" if f > 1e-9 * abs(lam.real) else f"its growing mode: real{where}"


def continuous_mode(J: np.ndarray) -> tuple[list[int], complex]:
    """(the axes whose largest real part is the loop's, to 1e-9; empty when the axes are
    coupled), the eigenvalue of the largest real part."""
    from afmgen.design.stability import eigenvalues  # noqa: PLC0415  (mpmath)

    blocks = eigenvalues(J)
    tops = [float(b.real.max()) for b in blocks]
    a = int(np.argmax(tops))
    lam = complex(blocks[a][np.argmax(blocks[a].real)])
    if len(blocks) != 3:
        return [], lam
    return [i for i, t in enumerate(tops) if abs(t - tops[a]) <= 1e-9 * abs(tops[a])], lam


def _abscissa(J: np.ndarray) -> float:
    from afmgen.design.stability import abscissa  # noqa: PLC0415  (mpmath)

    return abscissa(J)


def _amp_rows(desc) -> list[int]:
    from afmgen.modelfile.facts import amplifier_states  # noqa: PLC0415

    s = amplifier_states(desc.loop)
    return list(range(s.start, s.stop))


def without_amplifier(J: np.ndarray, rows: list[int], w: np.ndarray) -> np.ndarray:
    """J with the amplifier's lag removed: u_a = the command. Its rows read
    du_a/dt = w_a (u_cmd(w) - u_a), w_a = 2 pi bandwidth [1/s], with u_cmd independent of
    u_a (checked: the amplifier block of J is -diag(w_a)), so d u_cmd/dw = row / w_a and
    the other states see u_cmd through their u_a columns."""
    keep = [i for i in range(J.shape[0]) if i not in rows]
    if not np.allclose(J[np.ix_(rows, rows)], -np.diag(w), rtol=1e-12, atol=0):
        raise ValueError("the amplifier's rows of J are not its lag alone: the command reads u_a")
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
    if _abscissa(without_amplifier(J, rows, 2 * np.pi * np.asarray(amp.bandwidth, dtype=float))) >= 0:
        return ""
    bw = _per_axis(amp.bandwidth)
    s = smallest_stable_scale(J, rows)
    top = _per_axis([b * BANDWIDTH_SCALE_MAX for b in amp.bandwidth], ".3g")
    fix = (f"the continuous loop is stable from amplifier.bandwidth = {_per_axis([b * s for b in amp.bandwidth], '.3g')} "
           f"Hz ({s:.3g} times it, searched to 2 %; a firmware's sampled loop is checked on its own)") if s else (
        f"no bandwidth tried up to {top} Hz makes this law stable")
    return (f"the amplifier's lag is the cause (amplifier.bandwidth = {bw} Hz; the law is designed without it, and "
            f"the loop without the lag is stable); {fix}")


def observer_cause(desc) -> str:
    """An output-feedback loop whose state-feedback loop (a scenario of the same
    controller without observer) is stable: the observer is the cause."""
    sc = desc.scenario
    if sc.observer is None:
        return ""
    from afmgen.run.record import record  # noqa: PLC0415  (the sibling's loop, from the cache when it is there)

    siblings = [n for n, o in desc.model.scenarios.items() if o.controller == sc.controller and o.observer is None]
    if not siblings or _abscissa(record(desc.model, siblings[0], desc.loop.scan).loop.J) >= 0:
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
    return "the PD gains (4.21), tuned from the weights that [controller.pd] names, do not stabilise this plant"


def continuous_reason(desc, abscissa: float) -> str:
    """The refusal of an unstable continuous loop: its numbers, its cause, what to turn."""
    axes, lam = continuous_mode(desc.loop.J)
    head = f"the continuous closed loop is unstable (spectral abscissa {abscissa:.4g} 1/s; {mode_text(axes, lam)})"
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


def _stable_eps_h_scale(desc, Ts: float) -> float | None:
    """The smallest of 10, 100, 1000 times the firmware's eps_h_scale at which the dlqr
    observer loop is stable at Ts (each a new design), or None."""
    from afmgen.design.description import describe  # noqa: PLC0415
    from afmgen.design.firmware import spectral_radius  # noqa: PLC0415
    from afmgen.modelfile import with_changes  # noqa: PLC0415

    base = desc.model.firmware.eps_h_scale
    for k in (10.0, 100.0, 1000.0):
        other = with_changes(desc.model, {("firmware", "eps_h_scale"): base * k}, "eps_h_scale")
        if spectral_radius(describe(other, desc.scenario.name), Ts) < 1:
            return base * k
    return None


def sampled_reason(desc, Ts: float, radius: float, bound: Callable[[], str]) -> str:
    """The refusal of an unstable sampled loop at Ts [s]: its numbers, its cause, what to
    turn. ``bound()`` gives the largest-stable-Ts clause (only for the continuous law)."""
    from afmgen.design.firmware import dominant_mode, spectral_radius  # noqa: PLC0415

    axes, mu, _ = dominant_mode(desc, Ts)
    angle = abs(math.atan2(mu.imag, mu.real))
    mode = "real" if angle < 1e-9 else f"{_hz(angle / (2 * math.pi * Ts))} (modulo the sample rate)"
    head = (f"the sampled loop at Ts = {Ts:g} s is unstable (spectral radius {radius_text(radius)}; its growing mode: "
            f"{mode}{_on(axes)})")
    fw = desc.model.firmware
    observer = desc.firmware.maps.observer
    causes = []
    if desc.model.amplifier.dynamic and spectral_radius(desc, Ts, amplifier=False) < 1:
        causes.append(f"the amplifier's lag is the cause (amplifier.bandwidth = {_per_axis(desc.model.amplifier.bandwidth)} "
                      "Hz; the loop without it is stable at this Ts: a faster amplifier, or a design that includes it)")
    if fw.law == "dlqr":
        if spectral_radius(desc, Ts, force=False) < 1:
            causes.append("the discrete-time LQR is designed without the tip force (F_ts = 0) and its loop is stable "
                          "without it: the force's slope f_ts'(0) destabilises it (firmware.dlqr_weights, firmware.Ts)")
        if observer:
            k = _stable_eps_h_scale(desc, Ts)
            causes.append(f"the loop is stable with firmware.eps_h_scale = {k:g} (now {fw.eps_h_scale:g}): a slower "
                          "firmware observer" if k else
                          f"firmware.eps_h_scale up to 1000 times {fw.eps_h_scale:g} does not make it stable")
    else:
        causes.append(f"the continuous law sampled at Ts: {bound()} (or firmware.law = \"dlqr\", a law designed at Ts)")
    alias = _aliasing(desc, Ts, axes[0])
    if alias:
        causes.append(alias)
    if not causes:
        causes.append(f"the discrete-time LQR of the weights [controller.{fw.dlqr_weights}] does not stabilise the "
                      "sampled plant (firmware.dlqr_weights, firmware.Ts)")
    return f"{head}; " + "; ".join(causes)
