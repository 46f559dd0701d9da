"""Why an unsafe design is refused: each cause the refusal names is confirmed here by a
second, independent computation (another design, another discretisation)."""

import math
import re

import numpy as np
import pytest
import scipy.linalg as sla

from afmgen.design import safety
from afmgen.design.description import describe
from afmgen.design.diagnosis import radius_text
from afmgen.design.firmware import axis_index, plant_linear, spectral_radius
from afmgen.errors import InputError
from afmgen.modelfile import with_changes
from afmgen.run.build import checked

ONE_MHZ = {("firmware", "Ts"): 1e-6, ("firmware", "law"): "dlqr", ("firmware", "eps_h_scale"): 1000.0}


def _refusal(desc) -> str:
    with pytest.raises(InputError) as exc:
        safety.refuse(checked(desc), "generate", force=False)
    return str(exc.value)


def test_radius_near_one_has_the_digits_that_decide():
    assert radius_text(1 + 3.2e-6) == "1 + 3.2e-06"
    assert radius_text(1 - 1e-5) == "1 - 1e-05"
    assert radius_text(102.7) == "102.7"
    assert radius_text(1.058) == "1.058"


def test_amplifier_lag_is_named_with_the_smallest_stable_bandwidth(model):
    """pd behind a 100 kHz amplifier: unstable, stable without the lag; the bandwidth the
    message names is checked with two new designs just above and below it."""
    amp = with_changes(model, {("amplifier", "bandwidth"): 1e5}, "100 kHz")
    msg = _refusal(describe(amp, "pd"))
    assert "Ts" not in msg  # a continuous loop has no sample period
    m = re.search(r"the amplifier's lag is the cause \(amplifier\.bandwidth = 100000 Hz; .*\); the continuous loop is "
                  r"stable from amplifier\.bandwidth = (\S+) Hz \((\S+) times it, searched to 2 %", msg)
    assert m, msg
    assert "its growing mode: 1.62 MHz on x and y)" in msg  # x and y have the same spectrum
    f = float(m[1])
    assert f == pytest.approx(1e5 * float(m[2]), rel=1e-2)
    for scale, stable in ((1.03, True), (0.97, False)):
        other = with_changes(model, {("amplifier", "bandwidth"): f * scale}, "other")
        assert (safety.abscissa(describe(other, "pd")) < 0) is stable


def test_amplifier_is_part_of_the_sampled_loop(model):
    """The 1 MHz dlqr firmware behind a 50 kHz amplifier: its sampled loop, with the
    amplifier's lag in the plant, is unstable; without the lag it is stable. The radius is
    checked against a double-precision discretisation built here from (A, B) and the lag."""
    m = with_changes(model, {**ONE_MHZ, ("amplifier", "bandwidth"): 5e4}, "1 MHz, 50 kHz")
    desc = describe(m, "linear")
    msg = _refusal(desc)
    assert "the amplifier's lag is the cause (amplifier.bandwidth = 50000 Hz; the loop without it is stable" in msg
    assert spectral_radius(desc, 1e-6, amplifier=False) < 1
    A, B = plant_linear(desc)
    fm = desc.firmware.maps
    Ts, w = 1e-6, 2 * math.pi * 5e4
    radius = 0.0
    for a in range(3):
        ix = axis_index(12, a)
        M = np.zeros((6, 6))
        M[:4, :4], M[:4, 4], M[4, 4], M[4, 5] = A[np.ix_(ix, ix)], B[ix, a], -w, w
        E = sla.expm(M * Ts)
        K = np.zeros(5)
        K[:4] = fm.K_y[a, ix]
        radius = max(radius, max(abs(np.linalg.eigvals(E[:5, :5] + np.outer(E[:5, 5], K)))))
    assert radius > 1
    assert radius == pytest.approx(spectral_radius(desc, Ts), rel=1e-9)


def test_dlqr_names_the_force_slope_and_the_aliased_resonance(model):
    """k_t_star = 0.8 at 1 MHz: the cantilever's resonance sits at 1.007 times the sample
    rate, and the dlqr (designed with F_ts = 0) is stable without the force's slope."""
    soft = with_changes(model, {**ONE_MHZ, ("plant", "k_t_star"): 0.8}, "k 0.8")
    desc = describe(soft, "linear")
    msg = _refusal(desc)
    assert "the discrete-time LQR is designed without the tip force (F_ts = 0) and its loop is stable without it" in msg
    assert spectral_radius(desc, 1e-6, force=False) < 1 < spectral_radius(desc, 1e-6)
    f_t = math.sqrt(0.8 / 0.1**2 / 2e-12) / (2 * math.pi)  # K_t = k_t_star / eps^2, m_t of the thesis
    assert f"f_t Ts = {f_t * 1e-6:.3f} is near 1" in msg
    assert "largest stable Ts" not in msg  # the dlqr is designed at its Ts: another Ts is another design


def test_observer_is_named_when_the_state_feedback_loop_is_stable(model):
    literal = with_changes(model, {("observer", "combined", "literal"): True}, "literal")
    msg = _refusal(describe(literal, "combined-hgo"))
    assert msg.startswith("generate: combined-hgo: the continuous closed loop is unstable")
    assert "the observer is the cause: the state-feedback loop of the same law (nonlinear) is stable" in msg
    assert safety.abscissa(describe(literal, "nonlinear")) < 0


def test_dlqr_observer_names_the_smallest_stable_eps_h_scale(model):
    """combined-hgo with the dlqr law at 1 MHz and the thesis' observer speed (eps_h_scale
    = 1): unstable; the message names the smallest of 10, 100, 1000 that is stable, and a
    new design at that scale (and at the one below it) confirms it."""
    m = with_changes(model, {**ONE_MHZ, ("firmware", "eps_h_scale"): 1.0}, "1 MHz, thesis observer")
    msg = _refusal(describe(m, "combined-hgo"))
    found = re.search(r"the loop is stable with firmware\.eps_h_scale = (\S+) \(now 1\)", msg)
    assert found, msg
    k = float(found[1])
    assert k in (10.0, 100.0, 1000.0)
    for scale, stable in ((k, True), (k / 10, False)):
        other = with_changes(model, {**ONE_MHZ, ("firmware", "eps_h_scale"): scale}, "scale")
        assert (spectral_radius(describe(other, "combined-hgo"), 1e-6) < 1) is stable
