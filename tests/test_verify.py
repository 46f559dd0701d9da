"""`afmgen verify`: conditions of Appendices A/B, epsilon*, spectra.

Numbers are checked against the thesis (B.4 blocks), closed forms computed here with
numpy from the design matrices (a second method), the exact pencil eigenvalues, and
broken model files that must fail on the right condition."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from afmgen.errors import InputError
from afmgen.verify import conditions as C
from afmgen.verify import spectrum as S
from afmgen.verify.check import Verification, exit_code, read_expect, spectra, table
from afmgen.modelfile import load_model
from afmgen.design.laws import fts_slope, nonlinear_design
from afmgen.physics.model import axes_from_model, stacked_blocks
from conftest import OUTPUT_FEEDBACK, run_cli

MODELS = Path(__file__).parent / "models"
ROOT = Path(__file__).resolve().parent.parent
EXPECT = ROOT / "models" / "thesis.verify-expect.toml"
DOCS = ROOT / "docs" / "verify.md"


@pytest.fixture(scope="module")
def thesis(model):
    return model  # conftest's session-wide thesis model


@pytest.fixture(scope="module")
def checked(thesis):
    return C.check(thesis)


@pytest.fixture(scope="module")
def check_file():
    """C.check of a model file of tests/models/ at a grid, computed once per (file, grid)
    in this module (several tests look at the same broken model)."""
    memo = {}

    def check(name, grid):
        if (name, grid) not in memo:
            memo[name, grid] = C.check(load_model(MODELS / f"{name}.toml"), grid=grid)
        return memo[name, grid]

    return check


def _by_id(res):
    return {r.id: r for r in res.results}


def test_rank_and_printed_blocks(checked):
    r = _by_id(checked)["4.2.2 (4.17)"]
    assert r.passed and r.constants["rank"] == 6
    printed = [2.67e3, -1.07e7, -1.33e15, 1.07e19, 6.67e26, -8.00e30]  # (B.4), z_2 rows
    assert r.matrix.shape == (6, 18)
    for k, want in enumerate(printed):
        got = r.constants[f"A_2^{k} B_2 (z_2 row, x)"]
        assert float(f"{got:.3g}") == pytest.approx(want, rel=1e-12), k
        blk = r.matrix[:, 3 * k : 3 * k + 3]
        assert np.allclose(blk[3:6], want * np.eye(3), rtol=5e-3)  # diagonal per axis, same on x, y, z
        if k:
            assert np.allclose(blk[0:3], printed[k - 1] * np.eye(3), rtol=5e-3)  # z_1 rows: the previous block's z_2


def test_every_condition_has_a_verdict_and_constants(checked):
    ids = [r.id for r in checked.results]
    assert ids == C.ORDER
    for r in checked.results:
        assert isinstance(r.passed, bool)
        assert r.constants, r.id
        assert r.method, r.id
    eps = _by_id(checked)["4.2.2 (eps*)"].constants
    # epsilon* exists on the lateral axes; on z, V_s is not a Lyapunov function (below)
    assert 1e-9 < eps["epsilon* (x)"] == eps["epsilon* (y)"] < 1e-6
    assert np.isnan(eps["epsilon* (z)"])


def _weights(dom, a):
    return np.diag([1 / dom.e1[a], 1 / dom.e2[a]]), np.diag([1 / dom.z1[a], 1 / dom.z2[a]])


def _axis(M, a):
    i = [a, 3 + a]
    return M[np.ix_(i, i)]


def test_linear_bounds_match_closed_forms(thesis, checked):
    """A.4.1, A.5.1, A.5.2, A.5.3 are linear in e and z_f: their best constants are matrix
    norms / eigenvalues, computed here with numpy from the design (x axis)."""
    d = nonlinear_design(thesis).matrices
    axes, _ = axes_from_model(thesis.plant)
    b = stacked_blocks(axes)
    We, Wz = _weights(checked.domain, 0)
    P_s, P_f, A1, B2 = _axis(d["P_s"], 0), _axis(d["P_f"], 0), _axis(b["A12"], 0), b["B2"][[0, 3]][:, [0]]
    M = _axis(d["Q_z"], 0) + P_f @ B2 @ B2.T @ P_f / d["R"][0, 0]
    iWe, iWz = np.linalg.inv(We), np.linalg.inv(Wz)
    r = _by_id(checked)
    x = lambda cid, name: r[cid].found[name].sampled["x"]  # noqa: E731
    assert x("A.4.1", "c") == pytest.approx(np.linalg.norm(iWe @ P_s @ iWe, 2), rel=1e-6)
    assert x("A.5.1", "alpha_2") == pytest.approx(np.linalg.eigvalsh(iWz @ M @ iWz).min(), rel=1e-6)
    assert x("A.5.2", "b_1") == pytest.approx(np.linalg.norm(We @ A1 @ iWz, 2), rel=1e-6)
    assert x("A.5.3", "beta_1") == pytest.approx(np.linalg.norm(iWe @ P_s @ A1 @ iWz, 2), rel=1e-6)


def _slow_loop(thesis, k_F=0.0):
    """numpy: the slow closed loop abar_0 = (A_0 + B_0 K_s) e of (4.4)/(4.10), with F_ts
    linearised as k_F e_1z; and the quadratic form of (A.6)."""
    d = nonlinear_design(thesis).matrices
    axes, _ = axes_from_model(thesis.plant)
    b = stacked_blocks(axes)
    sel = np.zeros((3, 6))
    sel[2, 2] = 1
    A21 = b["A21"] + k_F * b["f2"] @ sel
    A11 = b["A11"] + k_F * b["f1"] @ sel
    iA2s = np.linalg.inv(b["A22s"])
    A0 = A11 - b["A12"] @ iA2s @ A21
    B0, P_s, R0, S0 = d["B0"], d["P_s"], d["R0"], d["S0"]
    Ks = -np.linalg.solve(R0, S0 @ A21 + 0.5 * B0.T @ P_s)
    Qp = iA2s.T @ d["Q_z"] @ iA2s
    W = Qp - Qp @ b["B2"] @ np.linalg.solve(R0, b["B2"].T @ Qp)
    H = 0.25 * P_s @ B0 @ np.linalg.solve(R0, B0.T @ P_s) + A21.T @ W @ A21  # (A.6) = e'He
    return A0 + B0 @ Ks, P_s, H


def test_slow_bounds_second_method(thesis, checked):
    """A.3.1(i) c_1, c_2 and A.4.2 alpha_1 on x from numpy's eigenvalues of the quadratic
    forms in box coordinates; both agree with the exact pencil and with the sampling."""
    Ab, P_s, H = _slow_loop(thesis)
    We, _ = _weights(checked.domain, 0)
    iWe = np.linalg.inv(We)
    r = _by_id(checked)
    h = np.linalg.eigvalsh(iWe @ _axis(H, 0) @ iWe)
    for name, want in (("c_1", h.min()), ("c_2", h.max())):
        br = r["A.3.1(i)"].found[name]
        assert br.exact["x"] == pytest.approx(want, rel=1e-7)
        assert br.sampled["x"] == pytest.approx(want, rel=1e-6)
    S_ = P_s @ Ab
    v = np.linalg.eigvalsh(iWe @ _axis((S_ + S_.T) / 2, 0) @ iWe)
    assert -r["A.4.2"].found["alpha_1"].exact["x"] == pytest.approx(-v.max(), rel=1e-7)


def test_dVs_indefinite_on_z(thesis, checked):
    """With f_ts'(0) the z axis' dV_s/dt is indefinite already in the linearisation (numpy),
    so A.4.2, A.6 and B.1 fail on z for any domain; they hold on x and y."""
    Ab, P_s, _ = _slow_loop(thesis, k_F=fts_slope(axes_from_model(thesis.plant)[1]))
    S_ = P_s @ Ab
    assert np.linalg.eigvalsh(_axis(S_ + S_.T, 2)).max() > 0
    assert np.linalg.eigvals(_axis(Ab, 2)).real.max() < 0  # the slow loop itself is stable
    r = _by_id(checked)
    for cid in ("A.4.2", "A.6", "4.2.1 (B.1)"):
        assert not r[cid].passed
        assert {w["axis"] for w in r[cid].worst.values()} & {"z"}
    assert r["A.4.2"].found["alpha_1"].meets is False
    assert r["A.4.2"].found["alpha_1"].exact["x"] < 0  # sup of dV ab/psi^2 on x: negative


def test_rank_deficient_cost_fails_exactly(checked):
    """p = 1/4 e'P_s B_0 R_0^-1 B_0'P_s e has rank 1 per axis (B_0 has one column per axis),
    so it vanishes on a line: A.2.1 and 2.3.1(c) fail, decided in exact arithmetic."""
    r = _by_id(checked)
    assert r["A.2.1"].found["min p/psi^2"].exact["x"] == pytest.approx(0, abs=1e-25)
    assert not r["A.2.1"].passed and not r["2.3.1(c)"].passed
    assert r["A.2.3"].passed and r["A.3.1(i)"].passed  # (A.5), (A.6) add a_2 terms: positive definite


def test_per_axis_constants_bound_the_full_box(thesis, checked):
    """The search is per axis; on random points of the full 12-dimensional box the summed
    ratio of A.3.1(i) stays within [c_1, c_2] (mediant inequality)."""
    r = _by_id(checked)["A.3.1(i)"]
    c1, c2 = r.constants["c_1"], r.constants["c_2"]
    rng = np.random.default_rng(1)
    num = den = 0.0
    for at in checked.terms:
        n = C.numeric(at.terms["A6"], at)
        dn = C.numeric(at.terms["psi"] ** 2, at)
        e1 = rng.uniform(-1, 1, 4000) * at.widths[0]
        e2 = rng.uniform(-1, 1, 4000) * at.widths[1]
        num, den = num + n(e1, e2, 0 * e1), den + dn(e1, e2, 0 * e1)
    ratio = num / den
    assert ratio.min() >= c1 * (1 - 1e-9) and ratio.max() <= c2 * (1 + 1e-9)


@pytest.mark.parametrize("name, failing", [
    ("verify_contact", "2.3.1(a)"),
    ("verify_undamped", "4.2.1(a)"),
    ("verify_eps_high", "4.2.2 (eps*)"),
])
def test_broken_models_fail_on_their_condition(checked, check_file, name, failing):
    assert _by_id(checked)[failing].passed or failing == "4.2.2 (eps*)"
    res = _by_id(check_file(name, 61))
    assert not res[failing].passed


def test_epsilon_bound_separates_weak_force_models(check_file):
    """The weak-force model satisfies eps < eps* at eps = 1e-9 and fails at eps = 0.1; eps*
    itself hardly depends on eps (the constants are slow-time quantities)."""
    lo = _by_id(check_file("verify_weak_force", 61))["4.2.2 (eps*)"]
    hi = _by_id(check_file("verify_eps_high", 61))["4.2.2 (eps*)"]
    assert lo.passed and not hi.passed
    assert lo.constants["epsilon*"] == pytest.approx(hi.constants["epsilon*"], rel=1e-2)
    assert 1e-9 < lo.constants["epsilon*"] < 0.1


def test_routh_on_known_polynomials():
    F = Fraction
    assert S.routh_unstable([F(1), F(4), F(1), F(-6)]) == 1  # (s-1)(s+2)(s+3)
    assert S.routh_unstable([F(1), F(2), F(-13), F(10)]) == 2  # (s-1)(s-2)(s+5)
    assert S.routh_unstable([F(1), F(0), F(-7), F(-6)]) is None  # zero pivot: inconclusive, not guessed
    q = [F(1), F(3), F(7), F(5)]  # (s+1)(s^2+2s+5): roots -1, -1 +- 2j
    assert S.routh_unstable(q) == 0
    assert S.abscissa(q) == pytest.approx(-1.0, rel=1e-8)
    assert S.abscissa([F(1), F(2), F(1)]) == pytest.approx(-1.0, rel=1e-6)  # double root


def test_cascade_spectrum_two_methods(thesis):
    """The cascade's loop: LAPACK (even balanced) reports a positive real part; the
    40-digit QR and the exact Routh test agree that it is stable, on every axis."""
    sp_ = S.spectrum(thesis, "cascaded-ehgo")
    assert sp_.verdict == "stable"
    for a in sp_.axes:
        assert a.verdict == "stable" and a.sensitivity < 0.5 * abs(a.max_re_mp)
        assert a.unstable_routh == 0
        assert a.max_re_mp < 0 and a.max_re_routh < 0
        assert a.max_re_mp == pytest.approx(a.max_re_routh, rel=1e-6)
    assert sp_.rk4_step == pytest.approx(3.69e-9, rel=1e-2)


def test_spectrum_inconclusive_when_methods_disagree():
    """At eps = 1e-9 (K_t = 1e18 N/m) the double Jacobian cannot decide: the verdict says
    so instead of guessing."""
    sp_ = S.spectrum(load_model(MODELS / "verify_weak_force.toml"), "nonlinear")
    assert sp_.verdict == "inconclusive" and not sp_.stable


@pytest.mark.parametrize("scenario", OUTPUT_FEEDBACK)
def test_separation_principle_exact_on_lateral_axes(thesis, scenario):
    assert S.separation_exact(thesis, scenario, 0) < 1e-30
    assert S.separation_exact(thesis, scenario, 1) < 1e-30


def _cli(capsys, *args):
    """`afmgen verify ARGS` in this process: (exit code, stdout, stderr)."""
    return run_cli(["verify", *args], capsys)


def test_cli_exit_1_on_necessary_failure(tmp_path, capsys):
    out = tmp_path / "undamped"
    code, _, err = _cli(capsys, "--model", MODELS / "verify_undamped.toml", "--out", out, "--grid", "41", "--quiet")
    assert code == 1, err
    data = json.loads((out / "verify.json").read_text())
    assert not {c["id"]: c for c in data["conditions"]}["4.2.1(a)"]["passed"]
    assert "4.2.1(a)" in data["failing"]["necessary"] and data["kinds"]["4.2.1(a)"]["kind"] == "necessary"


@pytest.mark.parametrize("flags, want", [((), 0), (("--strict",), 1)])
def test_cli_eps_high_default_and_strict(tmp_path, capsys, flags, want):
    """verify_eps_high fails sufficient-only conditions only (eps*, and 2.3.1(c), A.2.1 as
    every model): exit 0 by default, 1 with --strict."""
    out = tmp_path / "eps"
    code, _, err = _cli(capsys, "--model", MODELS / "verify_eps_high.toml", "--out", out, "--grid", "41", "--quiet",
                        *flags)
    assert code == want, err
    data = json.loads((out / "verify.json").read_text())
    assert data["necessary_passed"] and not data["passed"]
    assert not {c["id"]: c for c in data["conditions"]}["4.2.2 (eps*)"]["passed"]


def test_cli_bad_expect_file_exits_2_before_computing(tmp_path, capsys):
    bad = tmp_path / "expect.toml"
    bad.write_text('allowed_to_fail = ["A.9"]\n')
    code, _, err = _cli(capsys, "--model", MODELS / "verify_contact.toml", "--out", tmp_path / "o", "--expect", bad)
    assert code == 2
    assert err.count("\n") == 1 and "expect.toml" in err and "'A.9'" in err
    assert not (tmp_path / "o").exists()


def test_cli_writes_report_and_exit_codes(tmp_path, capsys):
    out = tmp_path / "v"
    code, _, err = _cli(capsys, "--model", MODELS / "verify_contact.toml", "--out", out, "--grid", "41", "--quiet")
    assert code == 1, err
    text = (out / "report.md").read_text()
    assert "2.3.1(a)" in text and "**FAIL**" in text
    raw = (out / "verify.json").read_text()
    assert "NaN" not in raw and "Infinity" not in raw  # strict JSON: non-finite numbers are null
    data = json.loads(raw)
    assert not {c["id"]: c for c in data["conditions"]}["2.3.1(a)"]["passed"]
    assert sorted(f.name for f in out.glob("fig_*.png")) == sorted(
        f"fig_{x}.png" for x in ["A_1", "A_2", "A_3", "A_4", "A_5", "A_6", "A_7", "A_8", "A_9", "A_10", "A_11", "B_1"])


def test_failed_design_still_reports_every_condition(check_file):
    res = check_file("verify_undamped", 41)
    assert [r.id for r in res.results] == C.ORDER
    eps = _by_id(res)["4.2.2 (eps*)"]
    assert not eps.passed and "no design" in eps.detail


def test_cli_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((MODELS / "verify_contact.toml").read_text().replace("e_2 = 1.2e-4", "e_2 = -1.2e-4"))
    code, _, err = _cli(capsys, "--model", bad, "--out", tmp_path / "o")
    assert code == 2
    assert err.strip() == "afmgen: bad.toml: verify.e_2: must be a finite number > 0 [m/s], got -0.00012"
    assert not (tmp_path / "o").exists()
    code, _, err = _cli(capsys, "--grid", "3", "--out", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1 and "--grid" in err
    gap = tmp_path / "gap.toml"
    gap.write_text((MODELS / "verify_undamped.toml").read_text().replace("contact_gap = 2e-10", "contact_gap = 2e-9 "))
    code, _, err = _cli(capsys, "--model", gap, "--out", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1 and "simulation.contact_gap" in err
    assert not (tmp_path / "o").exists()


def test_A54_decomposition_and_bound(thesis, checked):
    """A.5.4's left side, evaluated as printed (numpy, x axis), equals z_f'Mz_f + 2w'z_f
    (the decomposition behind delta_1, delta_2) and stays below delta_1 psi_f^2 + delta_2
    psi psi_f at random points."""
    d = nonlinear_design(thesis).matrices
    axes, _ = axes_from_model(thesis.plant)
    b = stacked_blocks(axes)
    iA2s = np.linalg.inv(b["A22s"])
    Qz, R, R0, P_s, P_f, B0, B2 = d["Q_z"], d["R"], d["R0"], d["P_s"], d["P_f"], d["B0"], b["B2"]
    Qp = iA2s.T @ Qz @ iA2s
    K = -np.linalg.solve(R, B2.T @ P_f)
    M = Qz + K.T @ R @ K
    dom = checked.domain
    r = _by_id(checked)["A.5.4"].constants
    rng = np.random.default_rng(2)
    for _ in range(200):
        e, zf = np.zeros(6), np.zeros(6)
        e[[0, 3]] = rng.uniform(-1, 1, 2) * [dom.e1[0], dom.e2[0]]
        zf[[0, 3]] = rng.uniform(-1, 1, 2) * [dom.z1[0], dom.z2[0]] * 10 ** rng.uniform(-3, 1)
        a2 = b["A21"] @ e
        s0 = B2.T @ Qp @ a2
        u_s = -np.linalg.solve(R0, s0 + 0.5 * B0.T @ P_s @ e)
        z_s = -iA2s @ (a2 + B2 @ u_s)
        z, u_c = zf + z_s, u_s + K @ zf
        p = 0.25 * e @ P_s @ B0 @ np.linalg.solve(R0, B0.T @ P_s @ e)
        p0 = p + a2 @ Qp @ a2
        lhs = p + z @ Qz @ z + u_c @ R @ u_c - p0 - 2 * s0 @ u_s - u_s @ R0 @ u_s
        w = Qz @ z_s + K.T @ R @ u_s
        rhs = zf @ M @ zf + 2 * w @ zf
        scale = abs(z @ Qz @ z) + abs(u_c @ R @ u_c) + abs(p0) + abs(u_s @ R0 @ u_s)
        assert lhs == pytest.approx(rhs, abs=1e-12 * scale)
        psi = np.hypot(e[0] / dom.e1[0], e[3] / dom.e2[0])
        psi_f = np.hypot(zf[0] / dom.z1[0], zf[3] / dom.z2[0])
        assert abs(rhs) <= (r["delta_1"] * psi_f**2 + r["delta_2"] * psi * psi_f) * (1 + 1e-9)


def test_interval_enclosures():
    """The prover's primitives enclose the true values: cos, F_ts(e_1)/e_1 (50-digit
    mpmath with the exact z_b), and products."""
    import mpmath as mp

    from afmgen.verify import certify as Z

    rng = np.random.default_rng(3)
    lo = rng.uniform(-7, 7, 500)
    hi = lo + rng.uniform(0, 3, 500)
    cI = Z._cos(lo, hi)
    for t in np.linspace(0, 1, 7):
        x = lo + t * (hi - lo)
        assert np.all(cI.lo <= np.cos(x)) and np.all(np.cos(x) <= cI.hi)
    tip = axes_from_model(load_model().plant)[1]
    zb = Z.exact_z_b(tip)
    a = rng.uniform(-1.5e-9, 1.4e-9, 200)
    b = a + rng.uniform(0, 1e-10, 200)
    G = Z._G(Z.I(a, b), tip, zb)
    mp.mp.dps = 50
    z = (mp.mpf(tip.R_H) / (30 * mp.mpf(tip.A_H))) ** (mp.mpf(1) / 6)
    for k in range(0, 200, 20):
        for t in (0, 0.5, 1):
            e = mp.mpf(a[k] + t * (b[k] - a[k]))
            g = z + e
            F = mp.mpf(tip.R_H) * tip.r_t / 180 / g**8 - mp.mpf(tip.A_H) * tip.r_t / 6 / g**2
            assert G.lo[k] <= F / e <= G.hi[k]
    x, y = Z.I(np.array([-1.0, 2.0]), np.array([3.0, 5.0])), Z.I(np.array([-2.0, -1.0]), np.array([1.0, 4.0]))
    p = x * y
    assert p.lo[0] <= -6 and p.hi[0] >= 3 and p.lo[1] <= -5 and p.hi[1] >= 20


@pytest.fixture(scope="module")
def certified(thesis):
    return C.check(thesis, certify=True)


def test_certify_proves_and_refutes_on_z(thesis, certified):
    import sympy as sp

    r = _by_id(certified)
    c1 = r["A.3.1(i)"].found["c_1"].certificate
    assert c1.status == "proved" and c1.constant > 0 and r["A.3.1(i)"].passed
    a1 = r["A.4.2"].found["alpha_1"].certificate
    assert a1.status == "counterexample" and not r["A.4.2"].passed
    # the counterexample, evaluated independently in 50 digits: dV_s/de abar_0 > 0 there
    at = certified.terms[2]
    tip = axes_from_model(thesis.plant)[1]
    e1, e2 = (sp.Float(x, 50) for x in a1.point)
    zb = (sp.Rational(tip.R_H) / (30 * sp.Rational(tip.A_H))) ** sp.Rational(1, 6)
    F = sp.Rational(tip.R_H) * sp.Rational(tip.r_t) / 180 / (zb + e1) ** 8 - sp.Rational(tip.A_H) * sp.Rational(tip.r_t) / 6 / (zb + e1) ** 2
    assert at.terms["A16"].subs({C.E1: e1, C.E2: e2, C.FTS: F}).evalf(50) > 0
    # the proved c_1 holds at random points of the z box (floats)
    n = C.numeric(at.terms["A6"], at)
    d = C.numeric(at.terms["psi"] ** 2, at)
    rng = np.random.default_rng(4)
    v1, v2 = rng.uniform(-1, 1, 20000), rng.uniform(-1, 1, 20000)
    ratio = n(v1 * at.widths[0], v2 * at.widths[1], 0 * v1) / d(v1 * at.widths[0], v2 * at.widths[1], 0 * v1)
    assert ratio.min() >= c1.constant
    assert not r["2.3.1(c)"].passed and r["A.2.3"].passed


# ---------------------------------------------------------------------------------------
# kinds of the conditions and the exit status


@pytest.fixture(scope="module")
def verification(thesis, checked, check_file):
    """Verification of the thesis model (default grid) and of tests/models/ files (grid 61),
    from the conditions the fixtures above already computed, and the spectra (once each)."""
    memo = {}

    def get(name):
        if name not in memo:
            if name == "thesis":
                memo[name] = Verification(thesis, checked, spectra(thesis))
            else:
                model = load_model(MODELS / f"{name}.toml")
                memo[name] = Verification(model, check_file(name, 61), spectra(model))
        return memo[name]

    return get


def test_every_condition_has_a_kind(checked):
    assert list(C.KIND) == C.ORDER  # no condition without a kind, none extra
    for cid, (kind, why) in C.KIND.items():
        assert kind in (C.NECESSARY, C.SUFFICIENT), cid
        assert why and "\n" not in why, cid
    for r in checked.results:
        assert r.kind == C.KIND[r.id][0]
    assert C.kind(C.spectrum_id("nonlinear")) == C.SPECTRUM_KIND and C.SPECTRUM_KIND[0] == C.NECESSARY
    with pytest.raises(KeyError):
        C.kind("A.9")
    # the kind table of docs/verify.md says the same
    rows = {}
    for line in DOCS.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[1] in (C.NECESSARY, C.SUFFICIENT):
            rows[cells[0].strip("`")] = cells[1]
    assert rows == {**{cid: k for cid, (k, _) in C.KIND.items()}, "spectrum (SCENARIO)": C.SPECTRUM_KIND[0]}


def test_kinds_in_table_report_and_json(verification):
    from afmgen.verify.check import as_json, report_text  # noqa: PLC0415

    v = verification("thesis")
    text = table(v)
    assert "2.3.1(c)       sufficient-only PASS" not in text  # it fails
    assert "2.3.1(c)       sufficient-only FAIL" in text and "2.3.1(a)       necessary       PASS" in text
    assert "every necessary condition holds" in text.splitlines()[-1]
    data = as_json(v)
    assert data["necessary_passed"] and not data["passed"]
    assert {c["id"]: c["kind"] for c in data["conditions"]} == {cid: k for cid, (k, _) in C.KIND.items()}
    assert data["kinds"]["spectrum (cascaded-ehgo)"]["kind"] == C.NECESSARY
    assert "| 4.2.2 (eps*) epsilon below the bound epsilon* of Theorem 4.2.2 | sufficient-only | **FAIL**" in \
        report_text(v, {})


def test_exit_codes_thesis(verification):
    v = verification("thesis")
    expect = read_expect(EXPECT, v.model.scenarios)
    assert set(v.failing()) == expect  # the expect file lists exactly what fails today
    assert v.failing(C.NECESSARY) == [] and v.necessary_passed and not v.passed
    assert exit_code(v) == 0
    assert exit_code(v, strict=True) == 1
    assert exit_code(v, strict=True, expect=expect) == 0
    assert exit_code(v, strict=True, expect=expect - {"4.2.2 (eps*)"}) == 1


@pytest.mark.parametrize("name, failing", [("verify_contact", "2.3.1(a)"), ("verify_undamped", "4.2.1(a)")])
def test_exit_codes_necessary_failures(verification, name, failing):
    v = verification(name)
    assert failing in v.failing(C.NECESSARY)
    expect = read_expect(EXPECT)
    for strict in (False, True):
        assert exit_code(v, strict=strict) == 1
        assert exit_code(v, strict=strict, expect=expect) == 1  # the thesis' expectations do not excuse it


def test_exit_codes_eps_high(verification):
    v = verification("verify_eps_high")
    assert v.failing() == ["2.3.1(c)", "A.2.1", "4.2.2 (eps*)"]  # sufficient-only, and every spectrum stable
    assert exit_code(v) == 0
    assert exit_code(v, strict=True) == 1
    assert exit_code(v, strict=True, expect=read_expect(EXPECT)) == 0
    with pytest.raises(InputError, match="unknown condition id 'spectrum \\(nope\\)'"):
        exit_code(v, expect={"spectrum (nope)"})


@pytest.mark.parametrize("text, needle", [
    ('allowed_to_fail = ["2.3.1(c)", "A.9"]\n', "unknown condition id 'A.9'"),
    ('allowed_to_fail = ["spectrum (nope)"]\n', "unknown condition id 'spectrum (nope)'"),
    ('allowed_to_fail = [3]\n', "unknown condition id 3"),
    ('allowed_to_fail = "A.2.1"\n', "must be a list"),
    ('allowed_to_fail = ["A.2.1", "A.2.1"]\n', "listed twice"),
    ('allowed = ["A.2.1"]\n', "unknown key 'allowed'"),
    ('# nothing\n', "missing key allowed_to_fail"),
    ('allowed_to_fail = ["A.2.1"\n', "not valid TOML"),
    ('allowed_to_fail = [\n  "A.2.1",\n  A.6\n]\n', "not valid TOML"),
])
def test_bad_expect_file(tmp_path, thesis, text, needle):
    f = tmp_path / "bad-expect.toml"
    f.write_text(text)
    with pytest.raises(InputError) as exc:
        read_expect(f, thesis.scenarios)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("bad-expect.toml: ") and needle in msg, msg
    with pytest.raises(InputError, match="cannot read"):
        read_expect(tmp_path / "missing.toml")


def test_expect_file_spectrum_ids(tmp_path, thesis):
    f = tmp_path / "e.toml"
    f.write_text('allowed_to_fail = ["spectrum (cascaded-ehgo)", "4.2.2 (eps*)"]\n')
    assert read_expect(f, thesis.scenarios) == {"spectrum (cascaded-ehgo)", "4.2.2 (eps*)"}
    assert read_expect(f) == {"spectrum (cascaded-ehgo)", "4.2.2 (eps*)"}  # any scenario without the model
    f.write_text("allowed_to_fail = []\n")
    assert read_expect(f) == set()
