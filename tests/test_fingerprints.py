"""The closed-loop results of the five thesis scenarios are bit-identical to the
fingerprints in tests/fingerprints/ (recorded with afmgen 0.1.0 before the package was
reorganised into stages): refactoring must never change a number."""

from pathlib import Path

import numpy as np
import pytest

from conftest import SCENARIOS

FINGERPRINTS = Path(__file__).resolve().parent / "fingerprints"


@pytest.mark.parametrize("reference", ["zero", "raster"])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_results_are_bit_identical_to_fingerprints(model, scenario, reference):
    from afmgen.run.runtime import simulate

    ref = np.load(FINGERPRINTS / f"{scenario}_{reference}.npz")
    r = simulate(model, scenario, reference=reference, t_end=1e-4, record_every=400,
                 integrator=model.scenarios[scenario].fixed_integrator)
    for name in ("t", "x", "u", "f_ts", "ref"):
        got = getattr(r, name)
        assert got.shape == ref[name].shape, name
        assert np.array_equal(got, ref[name]), f"{scenario}/{reference}: {name} differs (max {np.max(np.abs(got - ref[name])):.3g})"
