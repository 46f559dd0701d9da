"""The same closed loop in plain numpy: what a Python user writes first.

Built from the same model functions and the same design law as the generated C (only
the arithmetic differs), so it checks the code generation, compilation and C loop (not
the physics, which tests/test_symbolic.py and tests/test_design.py check), and it is the
baseline of the speed comparison (``make bench``). Not for long runs.
"""

from __future__ import annotations

import numpy as np

from afmgen import abi
from afmgen.design.description import describe
from afmgen.design.laws import NUMPY_OPS, controller
from afmgen.physics.model import f_ts, plant_rhs, raster_reference, stacked_axis
from afmgen.physics.observers import estimates, observer_rhs
from afmgen.modelfile.types import ModelFile


def closed_loop(model: ModelFile, scenario: str, p_ref: np.ndarray):
    """f(t, w) -> dw/dt of the closed loop (2.2) with the scenario's controller (and, for
    output feedback, its observer (5.8)/(5.12) and the saturated law (5.10)/(5.13)) and
    the amplifier of ``[amplifier]``, in numpy; p_ref = run-time parameters (afmgen.run.runtime.reference_parameters). Built
    from the design's law as written, not the collapsed map the C evaluates."""
    desc = describe(model, scenario)
    d, tip, ob = desc.design, desc.tip, desc.observer
    z_b = tip.z_b
    vec = stacked_axis(list(desc.axes))
    law = controller(NUMPY_OPS, d, list(desc.axes), lambda h: f_ts(h, tip, z_b))
    u_max = np.asarray(p_ref[abi.P.slice("u_max")], dtype=float)
    u_amp = np.asarray(p_ref[abi.P.slice("u_amp")], dtype=float)  # the amplifier's range
    amp = model.amplifier
    n_o = 3 * ob.n if ob is not None else 0

    def f(t, w):
        x = w[0:12]
        ref = np.array([float(r) for r in raster_reference(t, *abi.reference(p_ref), np)])
        if ob is None:
            u = law(x, ref)
        else:
            xh = [w[12 + 3 * j : 15 + 3 * j] for j in range(ob.n)]
            e1, e2, z1, z2, f_hat = estimates(vec, ob, xh, ref[0:3], ref[3:6])  # (5.9)
            u_raw = d.law(NUMPY_OPS, np.concatenate([e1, e2]), np.concatenate([z1, z2]), np.array([0.0, 0.0, f_hat[2]]))
            u = np.clip(u_raw, -u_max, u_max)
        F = np.array([0.0, 0.0, f_ts(x[2], tip, z_b)])
        u_in = np.minimum(np.maximum(u, -u_amp), u_amp)
        if amp.dynamic:  # first-order amplifier, rate clipped to the slew limit
            u_a = w[12 + n_o :]
            rate = 2 * np.pi * np.asarray(amp.bandwidth) * (u_in - u_a)
            if amp.slew_rate is not None:
                rate = np.clip(rate, -np.asarray(amp.slew_rate), np.asarray(amp.slew_rate))
            u_plant, extra = u_a, [rate]
        else:
            u_plant, extra = u_in, []
        dx = np.concatenate(plant_rhs(vec, x[0:3], x[3:6], x[6:9], x[9:12], u_plant, F))
        obs = observer_rhs(vec, ob, xh, x[0:3], x[6:9], u) if ob is not None else []  # the observer sees the command
        return np.concatenate([dx, *obs, *extra])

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
