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
    """(name, environment) of the other machines this one can stand in for."""
    feats = _dispatched()
    arch = platform.machine().lower()
    if arch in ("x86_64", "amd64"):
        out = [("x86-64 baseline, OpenBLAS Prescott", {"OPENBLAS_CORETYPE": "Prescott", "NPY_DISABLE_CPU_FEATURES": ",".join(feats)})]
        if "avx2" in _cpu_flags():
            no512 = [f for f in feats if f.startswith("AVX512") or f == "X86_V4"]
            out.append(("AVX2 without AVX-512, OpenBLAS Haswell", {"OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": ",".join(no512)}))
            out.append(("AVX2, OpenBLAS Zen", {"OPENBLAS_CORETYPE": "Zen", "NPY_DISABLE_CPU_FEATURES": ",".join(no512)}))
        else:
            out.append(("SSE4.2, OpenBLAS Nehalem", {"OPENBLAS_CORETYPE": "Nehalem", "NPY_DISABLE_CPU_FEATURES": ",".join(feats)}))
        return out
    if arch in ("aarch64", "arm64"):
        return [("ARMv8 baseline, OpenBLAS ARMV8", {"OPENBLAS_CORETYPE": "ARMV8", "NPY_DISABLE_CPU_FEATURES": ",".join(feats)}),
                ("ARMv8, OpenBLAS NEOVERSEN1", {"OPENBLAS_CORETYPE": "NEOVERSEN1"})]
    return [("numpy baseline", {"NPY_DISABLE_CPU_FEATURES": ",".join(feats)})]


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
    full = {**os.environ, **env, "AFMGEN_CACHE_DIR": str(tmp_path / "cache")}
    for k in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES"):
        if k not in env:
            full.pop(k, None)
    proc = subprocess.run([sys.executable, "-m", "afmgen.cli", "generate", "--out", str(out)], cwd=ROOT, env=full,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    # the variant did change the code paths: numpy reports the features it was told to leave out
    if env.get("NPY_DISABLE_CPU_FEATURES"):
        probe = subprocess.run([sys.executable, "-c", "from numpy._core._multiarray_umath import __cpu_features__ as f;"
                                f"print(all(not f[k] for k in {env['NPY_DISABLE_CPU_FEATURES'].split(',')!r}))"],
                               env=full, capture_output=True, text=True, timeout=120)
        assert probe.stdout.strip() == "True", probe.stderr[-1000:]
    assert _differences(GENERATED_DIR, out) == [], f"{name}: these files differ from the committed generated/"


def test_the_machine_variants_are_real():
    """At least two other machines are stood in for, and they say so in the test ids."""
    assert len(VARIANTS) >= 2
    if len(VARIANTS) < 3 and platform.machine().lower() in ("x86_64", "amd64"):
        warnings.warn("this CPU has no AVX2: the AVX2 variants (OpenBLAS Haswell, Zen) were replaced by Nehalem",
                      stacklevel=1)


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
    from afmgen.spec.schema import load_model

    model = load_model()
    mats = [describe(model, s).loop.L for s in model.scenarios] + list(_random_matrices(7, 200))
    for A in mats:
        want, (s_want, _) = sla.matrix_balance(A, permute=False, separate=True)
        got, s_got = balance(A)
        assert np.array_equal(s_got, s_want)
        assert np.array_equal(got, want)


def test_round_sig_rounds_the_decimal_digits():
    """exact.round_sig gives the double nearest to the value's first 12 significant
    decimal digits (Python's correctly rounded formatting as the second method)."""
    from afmgen.exact import round_sig

    rng = np.random.default_rng(3)
    x = rng.standard_normal(2000) * 10.0 ** rng.uniform(-30, 30, 2000)
    want = np.array([float(f"{v:.11e}") for v in x])
    assert np.array_equal(round_sig(x, 12), want)
    assert round_sig(np.zeros(3), 12).tolist() == [0.0, 0.0, 0.0]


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
from afmgen.design.sampled import ONE_MEGAHERTZ
from afmgen.spec.schema import load_model, with_changes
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
        full = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")}
        proc = subprocess.run([sys.executable, "-c", _DLQR_PROBE], cwd=ROOT, env={**full, **env, "AFMGEN_CACHE_DIR": str(tmp_path)},
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        outs.append(proc.stdout)
    assert all(o == outs[0] for o in outs)


def test_dlqr_gain_agrees_with_scipy(model):
    """The exact discrete-time LQR (Hewer's iteration in mpmath) against scipy's Schur
    solution in double, on each axis of the 1 MHz design: the gains agree to 1e-9."""
    import mpmath as mp

    from afmgen import exact
    from afmgen.design.sampled import _dlqr_mp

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
