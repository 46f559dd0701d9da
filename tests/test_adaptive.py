"""The adaptive integrators of the generated loop (docs/integrators.md): convergence orders,
exactness of the exponential method on a linear loop, the tolerance met on the thesis
runs, chunk invariance, and the faults of error control."""

from __future__ import annotations

import re

import mpmath as mp
import numpy as np
import pytest

from afmgen import abi
from afmgen.design.description import describe
from afmgen.errors import InputError
from afmgen.design import matfun
from afmgen.run import adaptive as ad
from afmgen.run import runtime
from afmgen.run.runtime import reference_parameters, simulate, simulator
from afmgen.modelfile.facts import SimStatus
from afmgen.modelfile.schema import load_model
from conftest import ROOT, SCENARIOS, run_cli


def _run(model, scenario, integrator, t_out, rtol, atol_m, ctl=None, x0=None, limits=None, **kw):
    """The C loop through its wrapper: the rows' tip positions and the call's result."""
    desc = describe(model, scenario)
    simr, _ = simulator(model, scenario)
    p = reference_parameters(model, "zero")
    span = float(t_out[1] - t_out[0])
    ctl = np.zeros(abi.CTL.size) if ctl is None else ctl
    etd = kw.pop("etd", None)
    if integrator == "etd3" and etd is None:
        etd = ad.etd_pair(desc, span, ad.n_levels(span))
        ctl[abi.CTL.offset("span")] = span
    t_stop = kw.pop("t_stop", t_out[-1])  # the run's end (a run cut into calls: the last call's)
    out = simr.run_adaptive(desc.x0 if x0 is None else x0, t_out, t_stop, integrator, rtol,
                            ad.atol_vector(desc, atol_m, observer=integrator != "etd3"), ctl, etd=etd, p=p,
                            **({"limits": limits} if limits is not None else {}), **kw)
    return out


def test_etd3_order_three_at_fixed_steps(model):
    """ETD3RK at a fixed level (rtol loose enough to accept every step, the smallest level
    pinned by ctl[abi.CTL.offset("etd_top")]): halving the step divides the tip error by 2^3 (nonlinear, 2 us)."""
    t_out = np.linspace(0.0, 2e-6, 3)  # span 1 us
    ref = _run(model, "nonlinear", "etd3", t_out, 1e-3, 1e-12, ctl=_level(14))["x"][:, :3]
    errs = []
    for lev in (4, 5, 6):
        out = _run(model, "nonlinear", "etd3", t_out, 0.5, 1.0, ctl=_level(lev))
        assert out["status"] == SimStatus.OK and out["rejected"] == 0 and out["steps"] == 2 * 2**lev
        errs.append(np.abs(out["x"][:, :3] - ref).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 2.7) & (orders < 3.5)), orders


def _level(lev):
    ctl = np.zeros(abi.CTL.size)
    ctl[abi.CTL.offset("etd_level")] = ctl[abi.CTL.offset("etd_top")] = lev
    return ctl


def test_dopri54_order_five_at_fixed_steps(model):
    """DOPRI54 at a fixed step (h_max, every step accepted): halving h divides the error at
    the step ends by 2^5; its rows between steps (the continuous extension) converge at
    order 4 or better."""
    t_end = 2e-6
    ref = simulate(model, "nonlinear", integrator="dopri5", dt=2e-11, t_end=t_end, record_every=1000)
    errs, dense = [], []
    at_steps = ref.t[::4]  # every 8e-8 s: step ends of all three step sizes (below the stability bound 3.5e-8 s)
    for h in (1.6e-8, 8e-9, 4e-9):
        out = _run(model, "nonlinear", "dopri54", at_steps, 0.5, 1.0, h_max=h)
        assert out["status"] == SimStatus.OK and out["rejected"] == 0
        errs.append(np.abs(out["x"][:, :3] - ref.x_t[::4]).max())
        mid = _run(model, "nonlinear", "dopri54", ref.t, 0.5, 1.0, h_max=h * 0.999)  # rows off the step ends
        dense.append(np.abs(mid["x"][:, :3] - ref.x_t).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 4.5) & (orders < 5.6)), orders
    dense_orders = np.log2(np.array(dense[:-1]) / np.array(dense[1:]))
    assert np.all(dense_orders > 3.7), dense_orders


def test_etd3_is_exact_on_a_linear_loop(model):
    """The linear controller on the x axis alone (z at the force equilibrium, no lateral
    force) is a linear loop: etd3 at any step equals exp(J t) w0, computed here by mpmath
    at 30 digits, to round-off, with the largest steps (rtol loose: every step accepted
    at the top of the ladder)."""
    desc = describe(model, "linear")
    x0 = np.zeros(desc.loop.n_w)
    x0[0], x0[6] = 3e-9, 3.1e-9  # x_tx, x_px
    t_out = np.linspace(0.0, 5e-5, 11)
    out = _run(model, "linear", "etd3", t_out, 0.5, 1.0, x0=x0)
    assert out["status"] == SimStatus.OK and out["steps"] == 10 and out["rejected"] == 0
    idx = list(range(0, desc.loop.n_w, 3))  # the x axis block
    with mp.workdps(30):
        A = mp.matrix(desc.loop.J[np.ix_(idx, idx)].tolist())
        exact = [np.array((mp.expm(A * mp.mpf(t)) * mp.matrix(x0[idx].tolist())).tolist(), dtype=float).ravel()
                 for t in t_out]
    got = out["x"][:, idx]
    scale = np.abs(np.array(exact)).max(axis=0)
    assert np.all(np.abs(got - np.array(exact)) <= 1e-12 * scale)
    assert np.all(out["x"][:, 1::3] == 0)  # y stays at rest
    # z too, but for the round-off of f_ts(z_b) = 0 (a difference of two 1e-11 N terms)
    assert np.abs(out["x"][:, 2::3][:, [0, 2]]).max() < 1e-24  # x_tz, x_pz [m]


def test_etd_tables_match_the_matrix_exponential(model):
    """The ladder's e^{hA} and phi_1 (doubling from the finest level) against mpmath's
    expm and (e^{hA} - I)(hA)^-1 at 40 digits, on the stiff combined-hgo z block."""
    from afmgen.design.stability import axis_blocks

    J = describe(model, "combined-hgo").loop.J
    idx = axis_blocks(J)[2]
    A = J[np.ix_(idx, idx)]
    lad = matfun.ladder(A, 5e-7, ad.n_levels(5e-7))
    with mp.workdps(40):
        for lev in (0, 12, 30):
            h = 5e-7 * 2.0**-lev
            Z = mp.matrix(A.tolist()) * h
            E = mp.expm(Z, method="pade")
            P1 = (E - mp.eye(len(idx))) * mp.inverse(Z)
            for got, want in ((lad[lev, 0], E), (lad[lev, 1], P1)):
                want = np.array(want.tolist(), dtype=float)
                assert np.abs(got - want).max() <= 1e-13 * np.abs(want).max(), lev


def _ladder_in_mpmath_matrices(A, span, levels):
    """The ladder as mpmath's matrices compute it: all the Taylor terms, every operation
    rounded by mpmath (the reference of matfun.ladder's integer matrices)."""
    import math

    import scipy.linalg as sla

    n = A.shape[0]
    out = np.zeros((levels + 1, 4, n, n))
    As, (sc, _) = sla.matrix_balance(A, permute=False, separate=True)
    back = sc[:, None] / sc[None, :]
    h_f = span / 2.0**levels
    norm = float(np.abs(As).sum(axis=0).max()) * h_f
    extra = max(0, math.ceil(math.log2(norm / 0.05))) if norm > 0.05 else 0
    with mp.workdps(matfun._DPS):
        I = mp.eye(n)
        Z = mp.matrix(As.tolist()) * (mp.mpf(h_f) / mp.mpf(2) ** extra)
        powers = [I]
        for _ in range(matfun._TAYLOR_TERMS):
            powers.append(powers[-1] * Z)
        phi = [sum((powers[j] / mp.factorial(j + k) for j in range(matfun._TAYLOR_TERMS)), mp.zeros(n, n)) for k in (1, 2, 3)]
        E = I + Z * phi[0]
        for lev in range(levels + extra, -1, -1):
            if lev <= levels:
                for m, X in enumerate((E, *phi)):
                    out[lev, m] = np.array(X.tolist(), dtype=float) * back
            p1, p2, p3 = phi
            phi = [p1 * (E + I) / 2, p2 / 2 + p1 * p1 / 4, p3 / 4 + p2 * (p1 + I) / 8]
            E = E * E
    return out


@pytest.mark.parametrize(("scenario", "which", "axis", "levels"), [
    ("nonlinear", "J", 0, None),  # a plant block
    ("nonlinear", "J", 0, 3),  # 7 doublings below the finest level: ||Z|| near 0.05, most Taylor terms count
    ("combined-hgo", "L", 2, None),  # stiff: its top levels go on in mpmath's raw numbers
])
def test_ladder_is_mpmaths_arithmetic(model, scenario, which, axis, levels):
    """The ladder on integer matrices gives mpmath's matrices' tables bit for bit (5e-7 s)."""
    from afmgen.design.stability import axis_blocks

    M = getattr(describe(model, scenario).loop, which)
    idx = axis_blocks(M)[axis]
    A = np.ascontiguousarray(M[np.ix_(idx, idx)])
    levels = ad.n_levels(5e-7) if levels is None else levels
    got = matfun.ladder(A, 5e-7, levels)
    want = _ladder_in_mpmath_matrices(A, 5e-7, levels)
    assert np.array_equal(got.view(np.int64), want.view(np.int64))


@pytest.fixture(scope="module")
def references(model):
    """Table 3.2 runs, 1 ms: dopri54 at rtol 1e-11 against etd3 at 1e-11 (two methods);
    combined-hgo's dopri54 at 1e-10 (its observer makes a tighter one 10^7 steps/ms)."""
    out = {}
    for sc in ("linear", "nonlinear", "pd", "combined-hgo"):
        a = simulate(model, sc, integrator="dopri54", rtol=1e-10 if sc == "combined-hgo" else 1e-11, t_end=1e-3)
        b = simulate(model, sc, integrator="etd3", rtol=1e-11, t_end=1e-3)
        peak = np.abs(a.x_t).max()
        assert np.abs(a.x_t - b.x_t).max() <= 1e-9 * peak, sc  # the two references agree
        out[sc] = (a.x_t, peak)
    return out


@pytest.mark.parametrize("scenario", ["linear", "nonlinear", "pd", "combined-hgo"])
@pytest.mark.parametrize("rtol", [1e-6, 1e-8])
def test_etd3_meets_its_tolerance(model, references, scenario, rtol):
    """The tip's error relative to its peak stays below rtol (Table 3.2 run, 1 ms)."""
    ref, peak = references[scenario]
    res = simulate(model, scenario, integrator="etd3", rtol=rtol, t_end=1e-3)
    assert np.abs(res.x_t - ref).max() <= rtol * peak


@pytest.mark.parametrize("scenario", ["linear", "pd"])
def test_dopri54_meets_its_tolerance(model, references, scenario):
    ref, peak = references[scenario]
    res = simulate(model, scenario, integrator="dopri54", rtol=1e-6, t_end=1e-3)
    assert np.abs(res.x_t - ref).max() <= 1e-6 * peak


@pytest.mark.parametrize("scenario,rtol", [("linear", 1e-6), ("linear", 1e-8), ("nonlinear", 1e-6), ("pd", 1e-6),
                                           ("pd", 1e-8)])
def test_auto_meets_its_tolerance(model, references, scenario, rtol):
    """auto (etd3, with dopri54 taking the stretches where its stability-bounded step is the
    longer) keeps the tip within rtol of the peak, and on pd it does hand over: the first
    microseconds, where etd3's steps are a few ns, go to dopri54, and the run takes fewer
    steps than etd3 alone."""
    ref, peak = references[scenario]
    res = simulate(model, scenario, integrator="auto", rtol=rtol, t_end=1e-3)
    assert np.abs(res.x_t - ref).max() <= rtol * peak
    if scenario == "pd":
        alone = simulate(model, scenario, integrator="etd3", rtol=rtol, t_end=1e-3)
        assert res.meta["steps"] < alone.meta["steps"] / 2


def _auto_ctl(span):
    """A fresh auto run's ctl: the row span, the rest 0."""
    ctl = np.zeros(abi.CTL.size)
    ctl[abi.CTL.offset("span")] = span
    return ctl


def test_auto_hands_over_and_back(model):
    """pd at rtol 1e-7: the C loop's turn state after a run that started in etd3's turn. Its
    first 10 us go to dopri54 at its largest step h_max (0.9 x its stability bound), and the
    run ends in etd3's turn once the loop settles (1 ms)."""
    desc = describe(model, "pd")
    h_max = runtime.H_MAX_SAFETY * runtime.stable_step(desc, "dopri54")[0]
    t_out = np.linspace(0.0, 1e-5, 21)
    span = float(t_out[1])
    ctl = _auto_ctl(span)
    out = _run(model, "pd", "auto", t_out, 1e-7, 1e-16, ctl=ctl, h_max=h_max, etd=ad.etd_pair(desc, span, ad.n_levels(span)))
    assert out["status"] == SimStatus.OK and ctl[abi.CTL.offset("auto_method")] == 1.0  # dopri54's turn
    assert out["steps"] <= 1e-5 / h_max + 2 * 20 * span / h_max  # about dopri54's fewest, not etd3's thousands
    res = simulate(model, "pd", integrator="auto", rtol=1e-7, t_end=1e-3)
    assert res.meta["steps"] < 4000


def test_auto_corners_on_its_landing_rows(model):
    """auto's dopri54 lands every 8 rows; reference corners (breaks) one ulp after or before
    such a row count as on it. pd's first 32 us (dopri54's turn: the transient), breaks next
    to rows 16, 24 (after) and 32 (before): calls of 8 rows give the rows and counts of one
    call bit for bit, and no sliver step ends the run."""
    desc = describe(model, "pd")
    h_max = runtime.H_MAX_SAFETY * runtime.stable_step(desc, "dopri54")[0]
    t_out = np.arange(65) * 5e-7
    span = float(t_out[1])
    breaks = np.array([np.nextafter(t_out[16], 1.0), np.nextafter(t_out[24], 1.0), np.nextafter(t_out[32], 0.0)])
    etd = ad.etd_pair(desc, span, ad.n_levels(span))
    kw = dict(h_max=h_max, etd=etd, breaks=breaks)
    ctl = _auto_ctl(span)
    one = _run(model, "pd", "auto", t_out, 1e-7, 1e-16, ctl=ctl, **kw)
    assert one["status"] == SimStatus.OK and len(one["x"]) == 65
    ctl, x, rows, steps = _auto_ctl(span), desc.x0, [], 0
    for g in range(0, 64, 8):
        out = _run(model, "pd", "auto", t_out[g + (g > 0):g + 9], 1e-7, 1e-16, ctl=ctl, x0=x, resume=g > 0,
                   t_stop=t_out[-1], **kw)
        assert out["status"] == SimStatus.OK, g
        rows.append(out["x"])
        x, steps = out["x_final"], steps + out["steps"]
    assert np.array_equal(np.vstack(rows), one["x"]) and steps == one["steps"]


def test_auto_refuses_observer_loops(model):
    with pytest.raises(InputError, match="--integrator: auto is for state-feedback loops"):
        simulate(model, "combined-hgo", integrator="auto", rtol=1e-6, t_end=1e-5)


@pytest.mark.parametrize("integrator", ["dopri54", "etd3", "auto"])
def test_chunks_do_not_change_the_result(model, monkeypatch, integrator):
    """A run cut into calls of 64 intervals (the C loop hands its state on in ctl; a multiple
    of etd3's longest step, 2^ETD_UP intervals) gives the same rows, peaks and counts as one
    call, bit for bit; the raster's corners included."""
    assert 64 % 2**ad.ETD_UP == 0
    runs = [dict(reference="raster", t_end=4e-4, record_every=2000, integrator=integrator),
            dict(t_end=2e-3, record_every=500, integrator=integrator)]  # settled: etd3's steps over 64 rows
    ones = [simulate(model, "nonlinear", **kw) for kw in runs]
    monkeypatch.setattr(runtime, "CHUNK_ROWS", 64)
    for kw, one in zip(runs, ones):
        many = simulate(model, "nonlinear", **kw)
        assert np.array_equal(one.x, many.x) and np.array_equal(one.t, many.t)
        for key in ("peak_abs_e1", "peak_abs_u", "steps", "rejected_steps", "saturated_steps"):
            assert one.meta[key] == many.meta[key], key
    assert ones[0].meta["reference_breaks"] == 1  # the raster's first reversal at T/4 (line period 1 ms)


def test_etd3_long_steps_keep_the_rows_accurate(model):
    """Once the loop settles, etd3 steps over 2^ETD_UP output intervals and writes the rows
    inside from its dense output: pd, 3 ms at rtol 1e-7 against dopri54 at 1e-11, every
    row within rtol of the peak, and the last 2 ms (4000 rows) in at most 4 x 4000 / 64 steps."""
    ref = simulate(model, "pd", integrator="dopri54", rtol=1e-11, t_end=3e-3, record_every=500)
    res = simulate(model, "pd", integrator="etd3", rtol=1e-7, t_end=3e-3, record_every=500)
    first = simulate(model, "pd", integrator="etd3", rtol=1e-7, t_end=1e-3, record_every=500)
    assert np.abs(res.x_t - ref.x_t).max() <= 1e-7 * np.abs(ref.x_t).max()
    assert res.meta["steps"] - first.meta["steps"] <= 4 * 4000 // 2**ad.ETD_UP


def test_rows_are_the_fixed_step_rows(model):
    """The adaptive rows sit where the fixed-step rows do, and end at t_end exactly."""
    a = simulate(model, "nonlinear", t_end=1.23e-5, record_every=700, integrator="rk4")
    b = simulate(model, "nonlinear", t_end=1.23e-5, record_every=700)
    assert np.array_equal(a.t, b.t) and b.t[-1] == 1.23e-5
    assert np.abs(a.x_t - b.x_t).max() <= 1e-7 * np.abs(a.x_t).max()


def test_non_finite_trials_end_in_step_underflow(model):
    """A state whose right-hand side is not finite (the tip on the surface, gap 0: the
    force 1/z^2 is infinite; the contact check switched off) makes every trial step
    non-finite: each is rejected and the step shrinks until it underflows, with the
    state it started from."""
    desc = describe(model, "nonlinear")
    x0 = desc.x0.copy()
    x0[2] = -desc.z_b
    for integrator in ("dopri54", "etd3"):
        out = _run(model, "nonlinear", integrator, np.linspace(0.0, 1e-6, 3), 1e-8, 1e-17, x0=x0,
                   limits=np.array([-1.0, 1e-3]))
        assert out["status"] == SimStatus.STEP_UNDERFLOW, integrator
        assert out["steps"] == 0 and out["rejected"] > 0 and np.array_equal(out["x_final"], x0)


def test_bad_tolerances_are_refused(model):
    for kw, needle in ((dict(rtol=0.0), "--rtol: must be a number in"), (dict(rtol=1e-20), "--rtol: must be a number in"),
                       (dict(rtol=float("nan")), "--rtol"), (dict(atol=-1.0), "--atol: must be a finite number >= 0"),
                       (dict(max_steps=0), "--max-steps"), (dict(integrator="rk4", rtol=1e-6), "only with an adaptive")):
        with pytest.raises(InputError, match=needle):
            simulate(model, "nonlinear", t_end=1e-6, **kw)


def test_rejected_long_steps_end_in_step_underflow(model):
    """A ladder of few levels (the C API allows it) and a tolerance it cannot meet: the
    long steps are rejected down the ladder to its finest level and the loop reports the
    step underflow (it used to read past the tables)."""
    desc = describe(model, "pd")
    simr, _ = simulator(model, "pd")
    span, up, levels = 5e-7, 6, 8  # levels 0 .. 8: steps of 64 spans down to span / 2
    etd = ad.etd_pair(desc, span * 2**up, levels)
    t_out = span * np.arange(0, 129)
    ctl = np.zeros(abi.CTL.size)
    ctl[abi.CTL.offset("span")], ctl[abi.CTL.offset("etd_top")], ctl[abi.CTL.offset("etd_level")] = span, -up, -up
    out = simr.run_adaptive(desc.x0, t_out, t_out[-1], "etd3", 1e-12, ad.atol_vector(desc, 1e-21, observer=False), ctl,
                            etd=etd, p=reference_parameters(model, "zero"))
    assert out["status"] == SimStatus.STEP_UNDERFLOW and out["steps"] == 0 and out["rejected"] >= 1


def _model_file(tmp_path, name, old, new):
    """The thesis model file with one edit, written to tmp_path/name, and loaded."""
    text = (ROOT / "models" / "thesis.toml").read_text()
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path, load_model(path)


def test_amplifier_voltage_tolerance_is_its_effect_on_the_piezotube(tmp_path):
    """With [amplifier] bandwidth = 1e5 Hz, the amplifier output's atol is the error that
    moves the piezotube by atol: K_p / T, times omega_a / omega_p for an amplifier faster
    than the piezotube (docs/integrators.md), here from the model file's numbers."""
    _, m = _model_file(tmp_path, "bw.toml", "# bandwidth = 1e5            #", "bandwidth = 1e5              #")
    desc = describe(m, "combined-hgo")
    omega_a, omega_p = 2 * np.pi * 1e5, np.sqrt(6e6 / 3.75e-3)  # 1/s: the amplifier's pole, the piezotube's
    atol = ad.atol_vector(desc, 1e-17, observer=False)
    np.testing.assert_allclose(atol[-3:], 1e-17 * 6e6 / 10.0 * omega_a / omega_p, rtol=1e-12)
    np.testing.assert_allclose(atol[:12], 1e-17 * np.repeat([1.0, np.sqrt(1.0 / 0.1**2 / 2e-12), 1.0,
                                                             np.sqrt(1.0 / 0.1**2 / 2e-12)], 3), rtol=1e-12)


def test_amplifier_bandwidth_runs_with_the_default_integrators(tmp_path):
    """The model file's own example [amplifier] bandwidth = 1e5 Hz: every scenario the
    safety gate lets through runs its default method over the whole Table 3.2 run, and
    its tip is within 2 rtol (the scenario's) of the tip's peak of a dopri54 reference at
    rtol 1e-11 (combined-hgo: 1e-10 over the first 20 us, its observer's peaking and the
    saturation, where the reference costs 1e6 steps).

    The bound: rtol holds each step's error; the defaults' global error on the thesis
    runs is 0.007 to 1.5 rtol (docs/integrators.md), so 2 rtol. The reference is checked
    against itself at a ten times looser rtol, to a tenth of the bound. (Before, etd3 stopped
    at t = 0 with a step size underflow on combined-hgo.)"""
    _, m = _model_file(tmp_path, "bw.toml", "# bandwidth = 1e5            #", "bandwidth = 1e5              #")
    refused = set()
    for sc in SCENARIOS:
        try:
            res = simulate(m, sc)
        except InputError as e:
            assert "continuous closed loop is unstable" in str(e) and "the amplifier's lag is the cause" in str(e), str(e)
            refused.add(sc)
            continue
        assert res.meta["status"] == "ok" and res.meta["integrator"] == m.scenarios[sc].options.integrator
        kw = dict(t_end=2e-5, record_every=50) if sc == "combined-hgo" else {}
        run = simulate(m, sc, **kw) if kw else res
        tight = 1e-10 if sc == "combined-hgo" else 1e-11
        ref = simulate(m, sc, integrator="dopri54", rtol=tight, **kw)
        loose = simulate(m, sc, integrator="dopri54", rtol=10 * tight, **kw)
        peak = np.abs(ref.x_t).max()
        bound = 2 * run.meta["rtol"]
        assert np.abs(loose.x_t - ref.x_t).max() / peak <= 0.1 * bound, sc
        assert np.abs(run.x_t - ref.x_t).max() / peak <= bound, sc
    assert refused == {"pd", "cascaded-ehgo"}  # unstable with the amplifier's lag: the gate's call, not the integrators'


def test_unstable_loop_with_force_runs_to_its_fault(tmp_path, capsys):
    """A soft cantilever (k_t_star 0.02 N/m) makes the linearised loop of nonlinear
    unstable, so no step of dopri54 is stable on it, and its step bound was 0 ("bad
    argument to the C loop" at t = 0). With --force the run goes on (dopri54 bounded by the
    loop's decaying modes) to the normal fault report: exit 3, one line with the time and
    the state. auto, dopri54 and etd3 reach the same contact, at the same time."""
    path, _ = _model_file(tmp_path, "soft.toml", "k_t_star = 1.0 ", "k_t_star = 0.02 ")
    times = []
    for integrator in (None, "dopri54", "etd3"):
        argv = ["simulate", "nonlinear", "--model", str(path), "--force", "--quiet"]
        code, _, err = run_cli(argv + (["--integrator", integrator] if integrator else []), capsys)
        assert code == 3 and err.count("\n") == 1 and "Traceback" not in err, err
        hit = re.search(r"^afmgen: simulation: jump-to-contact: .* at t = ([0-9.e+-]+) s \(step \d+\); x_t = \[.*\] m, "
                        r"gap z_b \+ x_tz = 2e-10 m, x_p = \[", err)
        assert hit, err
        times.append(float(hit.group(1)))
    assert 1e-3 < times[0] < 1.1e-3 and max(times) - min(times) <= 1e-4 * times[0], times
