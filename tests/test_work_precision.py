"""The work-precision harness: the error measure, the tolerance scales, the reference's
agreement on a short horizon, and the ratio and table logic on synthetic rows."""

import numpy as np
import pytest

from afmgen.tools import work_precision as wp


def test_relative_error_on_a_closed_form_case():
    # x_ref = A sin(w t) on three axes (amplitudes 1, 2, 4 nm); the solution has a phase
    # lag d: max |A (sin(w t) - sin(w t - d))| = 2 A sin(d / 2), over the peak A = 4 nm
    t = np.linspace(0.0, 1e-3, 20001)
    w, d = 2 * np.pi * 1e4, 1e-3
    amp = np.array([1e-9, 2e-9, 4e-9])
    ref = amp * np.sin(w * t)[:, None]
    x = amp * np.sin(w * t - d)[:, None]
    assert wp.relative_error(x, ref) == pytest.approx(2 * np.sin(d / 2), rel=1e-6)
    # an offset on one axis only: 0.3 nm over the 4 nm peak
    y = ref.copy()
    y[:, 0] += 3e-10
    assert wp.relative_error(y, ref) == pytest.approx(0.075, rel=1e-12)


@pytest.mark.parametrize("x, ref, message", [
    (np.zeros((3, 3)), np.zeros((4, 3)), "shapes differ"),
    (np.ones((3, 3)), np.zeros((3, 3)), "identically zero"),
])
def test_relative_error_refuses(x, ref, message):
    with pytest.raises(ValueError, match=message):
        wp.relative_error(x, ref)


def test_tolerance_scales():
    # 12 plant states and 3 observer states (one component, axes x, y, z), diagonal Jacobian
    rows = np.zeros((2, 15))
    rows[1, 0:12] = np.arange(1, 13) * 1e-9
    rows[1, 12:15] = [5.0, 0.0, 1e-30]
    J = np.diag(-np.arange(1.0, 16.0))  # diagonal: balancing leaves it, every scale is 1
    a = wp.tolerance_scales(rows, J, 12, 3)
    assert np.array_equal(a[0:12], rows[1, 0:12])
    # observers: max(peak, 1 * a_xt(axis) / 1): x 5 (its peak), y 2e-9 (axis y's x_t), z 3e-9
    assert np.allclose(a[12:15], [5.0, 2e-9, 3e-9], rtol=1e-15, atol=0)
    # a plant state that never moves gets scale 1, not 0 (atol 0 would ask for relative error only)
    rows[1, 4] = 0.0
    assert wp.tolerance_scales(rows, J, 12, 3)[4] == 1.0


def _row(method, error, wall, tol=None, dt=None):
    return {"scenario": "s", "method": method, "tol": tol, "dt_s": dt, "error": error, "wall_s_per_ms": wall,
            "steps": 1, "note": ""}


ROWS = [
    _row("generated rk4", 5e-6, 0.02, dt=4e-9),
    _row("generated rk4", 3e-7, 0.04, dt=2e-9),
    _row("generated rk4", 2e-9, 0.08, dt=1e-9),
    _row("generated imex", 4e-4, 0.01, dt=1e-9),
    _row("scipy Radau", 8e-7, 0.50, tol=1e-6),
    _row("scipy Radau", 1e-8, 0.90, tol=1e-8),
    _row("cvodes", 2e-7, 0.10, tol=1e-6),
    _row("cvodes", 1e-9, 0.20, tol=1e-9),
    _row("jitcode dopri5", None, None, tol=1e-10),  # stopped: no error, no time
]


def test_ratios_on_synthetic_rows():
    sc = {"scenario": "s", "rows": ROWS, "default": {"integrator": "imex", "dt_s": 1e-9}}
    got = {(q["kind"], q["accuracy"]): q for q in wp.ratios([sc])}
    # 1e-6: the fastest generated run with error <= 1e-6 is rk4 at 2e-9 s (3e-7, 0.04 s/ms);
    # peers with error <= 3e-7: cvodes 1e-6 (2e-7, 0.10) and 1e-9 (0.20), Radau 1e-8 (0.90)
    q = got[("fastest peer", 1e-6)]
    assert (q["generated"]["dt_s"], q["peer"]["method"], q["peer"]["tol"]) == (2e-9, "cvodes", 1e-6)
    assert q["ratio"] == pytest.approx(0.04 / 0.10)
    # 1e-8: rk4 at 1e-9 s (2e-9, 0.08); peers with error <= 2e-9: cvodes 1e-9 (0.20)
    q = got[("fastest peer", 1e-8)]
    assert q["ratio"] == pytest.approx(0.08 / 0.20)
    # 1e-9: no generated run is that accurate
    q = got[("fastest peer", 1e-9)]
    assert q["generated"] is None and q["ratio"] is None
    # Radau at 1e-6 accuracy: its fastest run with error <= 1e-6 is tol 1e-6 (0.50 s/ms)
    q = got[("scipy Radau", 1e-6)]
    assert q["peer"]["tol"] == 1e-6 and q["ratio"] == pytest.approx(0.04 / 0.50)
    # the default IMEX (dt 1e-9 s), whatever its error
    q = got[("generated imex at the default dt", 1e-6)]
    assert q["peer"]["error"] == 4e-4 and q["ratio"] == pytest.approx(0.04 / 0.01)


def test_ratio_without_a_peer_that_accurate():
    rows = [_row("generated dopri5", 1e-11, 0.3, dt=5e-10), _row("cvodes", 1e-9, 0.2, tol=1e-10)]
    q = next(q for q in wp.ratios([{"scenario": "s", "rows": rows}]) if q["accuracy"] == 1e-10)
    assert q["generated"]["error"] == 1e-11 and q["peer"] is None and q["ratio"] is None
    # no imex rows: no Radau / default-imex comparison
    assert {q["kind"] for q in wp.ratios([{"scenario": "s", "rows": rows}])} == {"fastest peer"}


def test_render_marks_unresolved_errors_and_prints_ratios():
    sc = {"scenario": "s", "t_end_s": 5e-3, "grid_s": 5e-7, "rows": ROWS, "skipped": ["rk4 dt = 1e-8 s"],
          "default": {"integrator": "imex", "dt_s": 1e-9},
          "reference": {"methods": ["cvodes, rtol 1e-13", "check"], "mutual": {"check": 5e-10}, "peak_x_t_m": 3e-9}}
    text = wp.render_work_precision({"quick": False, "scenarios": [sc]})
    lines = text.splitlines()
    assert "| generated rk4 | dt 1e-09 s | 2.00e-09 | 0.08 | 1 |  |" in lines
    assert "| cvodes | tol 1e-09 | 1.00e-09 ~ref | 0.2 | 1 |  |" in lines  # below 3 x 5e-10
    assert "| jitcode dopri5 | tol 1e-10 | – | – | 1 |  |" in lines
    assert ("| s | fastest peer | 1e-06 | generated rk4 dt 2e-09 s (3.00e-07, 0.04) | "
            "cvodes tol 1e-06 (2.00e-07, 0.1) | 0.4 |") in lines
    assert "Smallest error reported below: 1.00e-09" in text


def test_adaptive_methods_are_picked_up(monkeypatch):
    from afmgen.modelfile import facts

    monkeypatch.delattr(facts, "ADAPTIVE", raising=False)
    assert wp.adaptive_methods() == ()
    monkeypatch.setattr(facts, "ADAPTIVE", ("rk45",), raising=False)
    assert wp.adaptive_methods() == ("rk45",)


def test_reference_methods_agree_on_a_short_horizon(model, monkeypatch):
    # the linear loop over 20 us: the generated dopri5 at 2.5e-10 s, scipy's DOP853 at
    # rtol 1e-13 and the dopri5 at half the step agree far below the errors benchmarked
    case = wp.Case(model, "linear", t_end=2e-5)
    assert case.n_rows == 41 and case.grid[-1] == pytest.approx(2e-5)
    monkeypatch.setattr(wp, "cached", lambda key, compute: compute())
    ref = wp.reference(case, quiet=True)
    assert ref["dt_s"] == pytest.approx(2.5e-10)
    assert ref["x_t"].shape == (41, 3)
    assert set(ref["mutual"]) == {"scipy DOP853, rtol 1e-13", "generated dopri5, dt = 1.25e-10 s"}
    assert max(ref["mutual"].values()) < 1e-12
    # the model file's rk4 at dt 1e-9 s is measurably less accurate than that, and cvodes
    # at rtol 1e-6 far less
    x_rk4, steps = wp.run_generated(case, "rk4", dt=1e-9)
    assert steps == 20_000
    err_rk4 = wp.relative_error(x_rk4, ref["x_t"])
    assert 1e-13 < err_rk4 < 1e-9
    err_cv = wp.relative_error(wp.run_cvodes(case, 1e-6)[0], ref["x_t"])
    assert err_cv > 100 * err_rk4
