"""The same closed loop in plain numpy: what a Python user writes first.

Built from the same model functions and the same design law as the generated C (only
the arithmetic differs), so it checks the code generation, compilation and C loop (not
the physics, which tests/test_symbolic.py and tests/test_design.py check), and it is the
baseline of the speed comparison (``make bench``). Not for long runs.
"""

from __future__ import annotations

import numpy as np

from .config import ModelFile
from .design import NUMPY_OPS, controller, design
from .model import axes_from_model, f_ts, plant_rhs, raster_reference, stacked_axis


def closed_loop(model: ModelFile, scenario: str, p_ref: np.ndarray):
    """f(t, x) -> dx/dt of the closed loop (2.2) with the scenario's controller, in numpy
    (state feedback only); p_ref = run-time parameters (afmgen.runtime.reference_parameters)."""
    v = model.values
    d = design(v, model.scenarios[scenario])
    axes, tip = axes_from_model(v)
    z_b = tip.z_b
    vec = stacked_axis(axes)
    law = controller(NUMPY_OPS, d, v, lambda h: f_ts(h, tip, z_b))

    def f(t, x):
        ref = np.array([float(r) for r in raster_reference(t, *p_ref[0:3], np)])
        u = law(x, ref)
        F = np.array([0.0, 0.0, f_ts(x[2], tip, z_b)])
        dx = plant_rhs(vec, x[0:3], x[3:6], x[6:9], x[9:12], u, F)
        return np.concatenate(dx)

    return f


def rk4(f, x0: np.ndarray, t0: float, dt: float, n_steps: int) -> np.ndarray:
    """Classical RK4, ``n_steps`` fixed steps; returns the final state."""
    x = np.array(x0, dtype=float)
    for n in range(n_steps):
        t = t0 + n * dt
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
