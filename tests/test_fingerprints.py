"""The closed-loop results of the five thesis scenarios are bit-identical to the
fingerprints in tests/fingerprints/: refactoring must never change a number.

The design numbers that enter the C are the same on every machine (afmgen.exact), but the
C loop's results also depend on the toolchain that compiles and links it: the compiler
and its version, the C library (libm), the processor architecture. The fingerprints
record that toolchain in tests/fingerprints/toolchain.json. On the same toolchain the
runs must match bit for bit; on another one they are compared to ``TOLERANCE`` (relative
to each array's largest magnitude, per scenario) and the test says so in a warning, never silently.

Re-record (only when a change of the numbers is intended, and say why in the commit):
    .venv/bin/python tests/test_fingerprints.py --record
"""

import json
import platform
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from conftest import SCENARIOS  # noqa: E402

FINGERPRINTS = Path(__file__).resolve().parent / "fingerprints"
TOOLCHAIN = FINGERPRINTS / "toolchain.json"
ARRAYS = ("t", "x", "u", "f_ts", "ref")
REFERENCES = ("zero", "raster")
# On another toolchain: the largest difference allowed, relative to an array's largest
# magnitude, per scenario (and per array where they differ). A different compiler or libm
# changes single roundings; how far that carries in these 100 us runs was measured when
# the design numbers were made machine-independent (1 to 10 ulps on the gains and z_b):
# state feedback moved by at most 1.2e-12 of a peak of x or u and 9e-12 of pd's f_ts; combined-hgo by 3.8e-6 of x (its
# force estimate) and 1e-7 of u; cascaded-ehgo by 7e-10 of x but 0.16 of u and 0.03 of
# f_ts, because its saturated peaking transient is not determined to better than that
# (docs/integrators.md), so its u and f_ts are checked only coarsely there. The tolerances
# leave a factor of 10 or more over those (3 for cascaded-ehgo's u and f_ts).
TOLERANCE = {"linear": 1e-10, "nonlinear": 1e-10, "pd": 1e-10, "combined-hgo": {"x": 1e-4, "u": 3e-6, "f_ts": 1e-9},
             "cascaded-ehgo": {"x": 2e-8, "u": 0.5, "f_ts": 0.1}}
DEFAULT_TOLERANCE = 1e-10


def tolerance(scenario: str, name: str) -> float:
    tol = TOLERANCE.get(scenario, DEFAULT_TOLERANCE)
    return tol.get(name, DEFAULT_TOLERANCE) if isinstance(tol, dict) else tol


def toolchain() -> dict:
    """What the C loop's results depend on besides afmgen: machine, C library, compiler
    (its version line) and the simulation library's flags."""
    from afmgen.run.build import CFLAGS, compiler

    cc = compiler()
    try:
        version = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=60).stdout.splitlines()[0]
    except (OSError, subprocess.TimeoutExpired, IndexError):
        version = "unknown"
    libc = platform.libc_ver()
    return {"machine": platform.machine(), "libc": f"{libc[0]} {libc[1]}".strip(), "cc": version,
            "cflags": " ".join(CFLAGS)}


def _run(model, scenario, reference):
    from afmgen.run.runtime import simulate

    return simulate(model, scenario, reference=reference, t_end=1e-4, record_every=400,
                    integrator=model.scenarios[scenario].fixed_integrator)


@pytest.mark.parametrize("reference", REFERENCES)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_results_are_bit_identical_to_fingerprints(model, scenario, reference):
    ref = np.load(FINGERPRINTS / f"{scenario}_{reference}.npz")
    recorded, here = json.loads(TOOLCHAIN.read_text()), toolchain()
    same = recorded == here
    r = _run(model, scenario, reference)
    for name in ARRAYS:
        got = getattr(r, name)
        assert got.shape == ref[name].shape, name
        if same:
            assert np.array_equal(got, ref[name]), f"{scenario}/{reference}: {name} differs (max {np.max(np.abs(got - ref[name])):.3g})"
        else:
            scale = np.max(np.abs(ref[name]))
            err = np.max(np.abs(got - ref[name])) / scale if scale else np.max(np.abs(got))
            assert err <= tolerance(scenario, name), f"{scenario}/{reference}: {name} differs by {err:.3g} of its peak (> {tolerance(scenario, name):g})"
    if not same:
        diff = {k: (recorded.get(k), here.get(k)) for k in here if recorded.get(k) != here.get(k)}
        warnings.warn(f"fingerprints of {scenario}/{reference} were recorded on another toolchain {diff}: "
                      f"compared to {TOLERANCE.get(scenario, DEFAULT_TOLERANCE)} of each array's peak instead of bit for bit",
                      stacklevel=1)


def test_another_toolchain_is_compared_to_the_tolerance_and_says_so(model, monkeypatch):
    """On a toolchain other than the recorded one the run is compared to the tolerance,
    and a warning says so (here: the same run, with the record's compiler renamed)."""
    here = toolchain()
    monkeypatch.setattr(sys.modules[__name__], "toolchain", lambda: {**here, "cc": "another compiler 1.0"})
    with pytest.warns(UserWarning, match="recorded on another toolchain.*instead of bit for bit"):
        test_results_are_bit_identical_to_fingerprints(model, "pd", "zero")


def test_toolchain_record_names_what_the_results_depend_on():
    recorded = json.loads(TOOLCHAIN.read_text())
    assert set(recorded) == set(toolchain())
    assert all(isinstance(v, str) for v in recorded.values())
    assert recorded["machine"] and recorded["cc"] and "-ffp-contract=off" in recorded["cflags"]


def record() -> None:
    """Write the fingerprints and the toolchain they were recorded on."""
    from afmgen.modelfile.schema import load_model

    model = load_model()
    for scenario in SCENARIOS:
        for reference in REFERENCES:
            r = _run(model, scenario, reference)
            np.savez_compressed(FINGERPRINTS / f"{scenario}_{reference}.npz", **{k: getattr(r, k) for k in ARRAYS})
    TOOLCHAIN.write_text(json.dumps(toolchain(), indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python tests/test_fingerprints.py --record")
    record()
