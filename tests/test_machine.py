"""The generated tree is the same on every machine: `afmgen generate` run under other BLAS
kernels and numpy SIMD levels than this machine's reproduces the committed generated/
byte for byte, and the pieces that replace LAPACK and libm calls agree with them.

A machine is changed in a subprocess by two environment variables that select the code
paths a different CPU would take: OPENBLAS_CORETYPE (the kernel set of the OpenBLAS inside
numpy and scipy) and NPY_DISABLE_CPU_FEATURES (numpy's own SIMD dispatch, e.g. its
AVX-512 log10 and power). Each variant is one a real machine runs: the baseline of the
architecture with the oldest BLAS kernel, and (on x86 with AVX2) the AVX2 level without
AVX-512.
"""

import filecmp
import os
import platform
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from afmgen.paths import GENERATED_DIR

ROOT = Path(__file__).resolve().parent.parent


def _dispatched() -> list[str]:
    """numpy's dispatched SIMD features that this CPU has (the ones that can be disabled)."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith(("flags", "Features")):
            return set(line.split(":", 1)[1].split())
    return set()


def machine_variants() -> list[tuple[str, dict[str, str]]]:
    """(name, environment) of the other machines this one can stand in for. (In the
    OpenBLAS that numpy ships, Prescott selects its oldest kernel set, "Katmai", and Zen
    selects the Haswell kernels.)"""
    feats = _dispatched()
    arch = platform.machine().lower()
    if arch in ("x86_64", "amd64"):
        every = ",".join(feats)
        out = [("x86-64 baseline, OpenBLAS Prescott", {"OPENBLAS_CORETYPE": "Prescott", "NPY_DISABLE_CPU_FEATURES": every})]
        if "avx2" in _cpu_flags():
            no512 = ",".join(f for f in feats if f.startswith("AVX512") or f == "X86_V4")
            out.append(("AVX2 without AVX-512, OpenBLAS Haswell", {"OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": no512}))
            out.append(("AVX2, OpenBLAS Zen", {"OPENBLAS_CORETYPE": "Zen", "NPY_DISABLE_CPU_FEATURES": no512}))
        if "avx" in _cpu_flags():
            out.append(("AVX, OpenBLAS Sandybridge", {"OPENBLAS_CORETYPE": "Sandybridge", "NPY_DISABLE_CPU_FEATURES": every}))
        else:
            out.append(("SSE4.2, OpenBLAS Nehalem", {"OPENBLAS_CORETYPE": "Nehalem", "NPY_DISABLE_CPU_FEATURES": every}))
        return out
    if arch in ("aarch64", "arm64"):
        return [("ARMv8 baseline, OpenBLAS ARMV8", {"OPENBLAS_CORETYPE": "ARMV8", "NPY_DISABLE_CPU_FEATURES": ",".join(feats)}),
                ("ARMv8, OpenBLAS NEOVERSEN1", {"OPENBLAS_CORETYPE": "NEOVERSEN1"})]
    return [("numpy baseline", {"NPY_DISABLE_CPU_FEATURES": ",".join(feats)})]


_PROBE = """
import ctypes, glob, os, numpy
from numpy._core._multiarray_umath import __cpu_features__ as f
libs = glob.glob(os.path.join(os.path.dirname(numpy.__file__), os.pardir, "numpy.libs", "*openblas*"))
name = "?"
for p in libs:
    for sym in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
        fn = getattr(ctypes.CDLL(p), sym, None)
        if fn is not None:
            fn.restype = ctypes.c_char_p
            name = fn().decode()
            break
print(name)
print(",".join(sorted(k for k, v in f.items() if v)))
"""


def _env(env: dict[str, str], **extra) -> dict[str, str]:
    full = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")}
    return {**full, **env, **extra}


def probe(env: dict[str, str]) -> tuple[str, set[str]]:
    """(OpenBLAS core name, numpy's active CPU features) of a process with ``env``."""
    proc = subprocess.run([sys.executable, "-c", _PROBE], env=_env(env), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-1000:]
    core, feats = proc.stdout.splitlines()
    return core, set(feats.split(",")) - {""}


VARIANTS = machine_variants()


def _differences(a: Path, b: Path) -> list[str]:
    out = []
    for scenario in sorted(p.name for p in a.iterdir() if p.is_dir()):
        cmp = filecmp.dircmp(a / scenario, b / scenario)
        names = sorted(n for n in cmp.left_only if not n.startswith(("lib", "main_")) or n.endswith(".c"))
        out += [f"{scenario}/{n} (missing)" for n in names]
        _, mismatch, errors = filecmp.cmpfiles(a / scenario, b / scenario, cmp.common_files, shallow=False)
        out += [f"{scenario}/{n}" for n in mismatch + errors]
    return out


@pytest.mark.parametrize("name,env", VARIANTS, ids=[v[0] for v in VARIANTS])
def test_generate_on_another_machine_reproduces_the_committed_tree(name, env, tmp_path):
    """The committed generated/ is what `afmgen generate` writes under another CPU's code paths."""
    out = tmp_path / "generated"
    proc = subprocess.run([sys.executable, "-m", "afmgen.cli", "generate", "--out", str(out)], cwd=ROOT,
                          env=_env(env, AFMGEN_CACHE_DIR=str(tmp_path / "cache")), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    # the variant did change numpy's code paths: it reports the features it was told to leave out as absent
    _, active = probe(env)
    assert not active & set(filter(None, env.get("NPY_DISABLE_CPU_FEATURES", "").split(",")))
    assert _differences(GENERATED_DIR, out) == [], f"{name}: these files differ from the committed generated/"


def test_the_machine_variants_are_real():
    """The variants run other BLAS kernels than this machine's (OpenBLAS names the kernel
    set it selected) and, where numpy dispatches SIMD code here, other numpy code paths."""
    native_core, native_feats = probe({})
    seen = {name: probe(env) for name, env in VARIANTS}
    cores = {native_core} | {c for c, _ in seen.values()}
    warnings.warn(f"OpenBLAS kernels: native {native_core}, " + ", ".join(f"{n}: {c}" for n, (c, _) in seen.items()),
                  stacklevel=1)
    assert len(VARIANTS) >= 2 and len(cores) >= 2 and "?" not in cores
    if _dispatched():
        assert any(f != native_feats for _, f in seen.values())


def _random_matrices(seed: int, count: int):
    rng = np.random.default_rng(seed)
    for k in range(count):
        n = int(rng.integers(2, 14))
        A = rng.standard_normal((n, n)) * 10.0 ** rng.uniform(-12, 12, (n, n))
        A[rng.random((n, n)) < 0.3] = 0.0
        yield A


def test_balance_is_lapacks_balancing():
    """exact.balance (plain Python) gives LAPACK's scaling-only balancing bit for bit, on
    the loops' Jacobians and on badly scaled random matrices."""
    from afmgen.design import describe
    from afmgen.exact import balance
    from afmgen.modelfile.schema import load_model

    model = load_model()
    mats = [describe(model, s).loop.L for s in model.scenarios] + list(_random_matrices(7, 200))
    for A in mats:
        want, (s_want, _) = sla.matrix_balance(A, permute=False, separate=True)
        got, s_got = balance(A)
        assert np.array_equal(s_got, s_want)
        assert np.array_equal(got, want)


def _round_fraction(x, digits: int) -> float:
    """Second method: x (a Fraction) to ``digits`` significant digits, half to even, in
    integer arithmetic."""
    from fractions import Fraction

    if x == 0:
        return 0.0
    e = len(str(abs(x.numerator) // abs(x.denominator))) - 1 if abs(x) >= 1 else -len(str(abs(x.denominator) // abs(x.numerator)))
    while abs(x) >= Fraction(10) ** (e + 1):
        e += 1
    while abs(x) < Fraction(10) ** e:
        e -= 1
    q = x / Fraction(10) ** (e - digits + 1)
    n, r = divmod(q.numerator, q.denominator)
    if 2 * r > q.denominator or (2 * r == q.denominator and n % 2):
        n += 1
    return float(Fraction(n) * Fraction(10) ** (e - digits + 1))


def test_round_sig_rounds_the_decimal_digits():
    """exact.round_sig gives the double nearest to the value's first 12 significant digits,
    rounded half to even from the exact value: against exact fractions, on doubles, on
    exact ties, and on 50-digit values a hair above or below a tie."""
    from fractions import Fraction

    import mpmath as mp

    from afmgen.exact import round_decimal, round_sig

    rng = np.random.default_rng(3)
    x = rng.standard_normal(500) * 10.0 ** rng.uniform(-30, 30, 500)
    x = np.concatenate([x, [123456789012.5, 123456789013.5, -2.5, 0.125, 1e22]])
    assert round_sig(x, 12).tolist() == [_round_fraction(Fraction(v), 12) for v in x.tolist()]
    assert round_sig(np.zeros(3), 12).tolist() == [0.0, 0.0, 0.0]
    with mp.workdps(50):
        for k in range(200):
            tie = mp.mpf(int(rng.integers(10**11, 10**12)) * 10 + 5) * mp.mpf(10) ** int(rng.integers(-40, 20))
            for v in (tie * (1 + mp.mpf(10) ** -40), tie * (1 - mp.mpf(10) ** -40)):
                n, ex = v.man_exp
                assert round_decimal(v, 12) == _round_fraction(Fraction(n) * Fraction(2) ** ex, 12)


def test_powers_are_rounded_once():
    """exact.power and the sixth root of z_b against 60-digit mpmath (a second precision)."""
    import mpmath as mp

    from afmgen.exact import power, sixth_root_ratio

    with mp.workdps(60):
        for x, y in [(0.1, 2), (1e-7, 3), (3.7e-3, 2.5), (0.1, 1)]:
            assert power(x, y) == float(mp.power(mp.mpf(x), mp.mpf(y)))
        assert sixth_root_ratio(1.3e-70, 1e-19, 30) == float(mp.root(mp.mpf(1.3e-70) / (30 * mp.mpf(1e-19)), 6))


_DLQR_PROBE = """
from afmgen.design import describe
from afmgen.design.firmware import ONE_MEGAHERTZ
from afmgen.modelfile.schema import load_model, with_changes
m = with_changes(load_model(), ONE_MEGAHERTZ, "1 MHz")
for s in ("nonlinear", "combined-hgo"):
    it = describe(m, s).firmware.internal
    print(s, [v.hex() for v in it.law.ravel().tolist()], None if it.obs is None else [v.hex() for v in it.obs.ravel().tolist()])
"""


def test_dlqr_firmware_is_the_same_on_another_machine(tmp_path):
    """The 1 MHz firmware (discrete-time LQR, exact zero-order hold) has the same constants,
    to the bit, under every machine variant as natively."""
    outs = []
    for env in [{}] + [v[1] for v in VARIANTS]:
        proc = subprocess.run([sys.executable, "-c", _DLQR_PROBE], cwd=ROOT, env=_env(env, AFMGEN_CACHE_DIR=str(tmp_path)),
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        outs.append(proc.stdout)
    assert all(o == outs[0] for o in outs)


def test_dlqr_gain_agrees_with_scipy():
    """The exact discrete-time LQR (Hewer's iteration in mpmath) against scipy's Schur
    solution in double, on random well-conditioned 4-state systems: the gains agree to 1e-9."""
    import mpmath as mp

    from afmgen import exact
    from afmgen.design.firmware import _dlqr_mp

    rng = np.random.default_rng(11)
    for _ in range(5):
        n = 4
        Ad = np.eye(n) + 0.05 * rng.standard_normal((n, n))
        Bd = rng.standard_normal((n, 1))
        Q, R = np.diag(rng.uniform(0.5, 2, n)), np.array([[rng.uniform(0.5, 2)]])
        P = sla.solve_discrete_are(Ad, Bd, Q, R)
        K_ref = -np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        with mp.workdps(exact.DPS):
            K = exact.to_float(_dlqr_mp(*(exact.to_mp(M) for M in (Ad, Bd, Q, R))))
        assert np.allclose(K, K_ref, rtol=1e-9, atol=0)


@pytest.mark.parametrize("composite", ["derived", "printed"])
@pytest.mark.parametrize("controller", ["linear", "nonlinear", "pd"])
def test_exact_law_matrix_is_the_casadi_jacobian_to_rounding(model, controller, composite):
    """K of the collapsed law (the law evaluated exactly, rounded once) against CasADi's
    Jacobian of the same law in double: the same map to a few ulps, for every law."""
    import casadi as cs

    from afmgen.design.laws import DESIGNERS
    from afmgen.design.loop import CASADI_OPS, law_matrix
    from afmgen.modelfile.schema import with_changes

    if controller != "pd":
        model = with_changes(model, {("controller", controller, "composite"): composite}, composite)
    elif composite == "printed":
        model = with_changes(model, {("controller", "pd", "weights"): "linear"}, "pd on the linear weights")
    d = DESIGNERS[controller](model)
    w = cs.SX.sym("w", 15)
    J = np.array(cs.evalf(cs.jacobian(d.law(CASADI_OPS, w[0:6], w[6:12], w[12:15]), w)))
    K = law_matrix(d)
    assert np.count_nonzero(K) == np.count_nonzero(J) > 0
    assert np.allclose(K, J, rtol=8 * np.finfo(float).eps, atol=0)


_NOISE = """
import sys
from pathlib import Path
import numpy as np
import numpy.linalg as nla
import scipy.linalg as sla

rng = np.random.default_rng(5)
calls = []


def noisy(r):
    if isinstance(r, np.ndarray) and r.dtype.kind in "fc":
        return r * (1 + 1e-10 * rng.standard_normal(r.shape))
    if isinstance(r, np.floating):
        return type(r)(r * (1 + 1e-10 * rng.standard_normal()))
    if isinstance(r, tuple) and not hasattr(r, "_fields"):
        return tuple(noisy(x) for x in r)
    return r


def wrap(name, f):
    def g(*a, **k):
        calls.append(name)
        return noisy(f(*a, **k))
    return g


for mod in (sla, nla):
    for n in [n for n in dir(mod) if not n.startswith("_") and callable(getattr(mod, n))]:
        if not (isinstance(getattr(mod, n), type) and issubclass(getattr(mod, n), BaseException)):
            setattr(mod, n, wrap(mod.__name__ + "." + n, getattr(mod, n)))
for n in ("exp", "log", "log10", "power", "sum", "dot", "einsum", "matmul", "kron", "logspace", "hypot"):
    setattr(np, n, wrap("np." + n, getattr(np, n)))

from afmgen.codegen import generate
from afmgen.modelfile.schema import load_model

m = load_model()
bad = [f"{s}/{n}" for s in m.scenarios for n, t in generate(m, s).items() if (Path(sys.argv[1]) / s / n).read_text() != t]
print(len(calls), sorted(set(calls)))
print(bad)
"""


def test_no_blas_or_lapack_digit_reaches_the_tree(tmp_path):
    """Every result of numpy's and scipy's linear algebra, and of numpy's vectorised
    transcendental functions and reductions, perturbed by 1e-10 relative: the generated
    tree is still the committed one byte for byte (those results only start or precondition
    iterations that converge to the exact values; nothing is taken from them)."""
    proc = subprocess.run([sys.executable, "-c", _NOISE, str(GENERATED_DIR)], cwd=ROOT,
                          env=_env({}, AFMGEN_CACHE_DIR=str(tmp_path)), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    counted, bad = proc.stdout.splitlines()[-2:]
    n_calls, names = counted.split(" ", 1)
    assert int(n_calls) > 100 and "scipy.linalg.solve_continuous_are" in names  # the perturbation did reach the design
    assert bad == "[]", f"files that changed: {bad}"
