"""Run stage: metrics of one simulated run (a ``Result``), shared by the report and the sweep.

The settling time and the composite cost J_c read the recorded rows, so they depend on
the recording period (``record_every``); the peaks of ``Result.meta`` do not.
"""

from __future__ import annotations

import numpy as np

from afmgen.design.laws import design
from afmgen.physics.model import axes_from_model
from afmgen.run.runtime import Result
from afmgen.modelfile.types import ModelFile


def settling_time(t: np.ndarray, err: np.ndarray, fraction: float = 0.02) -> float:
    """First time after which |err| stays within ``fraction`` of its initial magnitude
    (the 2 % settling time); inf if it never does; 0 for a zero initial error."""
    e = np.abs(np.asarray(err, dtype=float))
    band = fraction * e[0]
    if e[0] == 0:
        return 0.0
    outside = np.nonzero(e > band)[0]
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < len(t) else float("inf")


def trapezoid(t: np.ndarray, y: np.ndarray) -> float:
    """Integral of samples y(t) by the trapezoidal rule."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def sp_coordinates(model: ModelFile, res: Result) -> tuple[np.ndarray, np.ndarray]:
    """(e (N, 6), z (N, 6)) of (2.11) from a result's plant rows."""
    axes, _ = axes_from_model(model.plant)
    k_t = np.array([ax.k_t for ax in axes])
    eps = axes[0].eps
    e = np.hstack([res.x_t - res.ref[:, 0:3], res.v_t - res.ref[:, 3:6]])
    z = np.hstack([k_t * (res.x_p - res.x_t), eps * k_t * (res.v_p - res.v_t)])
    return e, z


def composite_cost(model: ModelFile, res: Result) -> tuple[float, float]:
    """(J_c, V_s(e_0)): the composite cost (4.19) along the run, with s = 0 and
    p(e) = 1/4 e'P_s B_0 R_0^-1 B_0' P_s e (A.1), against the slow value V_s = e_0'P_s e_0
    (Theorem 4.2.1). Weights and P_s of the nonlinear design (Table 4.1)."""
    d = design(model, "nonlinear")
    m = d.matrices
    W = 0.25 * m["P_s"] @ m["B0"] @ np.linalg.solve(m["R0"], m["B0"].T) @ m["P_s"]
    e, z = sp_coordinates(model, res)
    run = (np.einsum("ni,ij,nj->n", e, W, e) + np.einsum("ni,ij,nj->n", z, m["Q_z"], z)
           + np.einsum("ni,ij,nj->n", res.u, m["R"], res.u))
    e0 = e[0]
    return trapezoid(res.t, run), float(e0 @ m["P_s"] @ e0)
