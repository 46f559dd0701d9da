"""Benchmark of the ensemble loop: steps per second of N trajectories of one scenario in
one call (``afmgen.run.ensemble.simulate_many``) against the single-trajectory C loop
(``afmgen.run.runtime``'s ``<p>_simulate``), one core, and the bitwise check of every
trajectory against its single run.

    python -m afmgen.tools.bench_ensemble [--quick]
"""

from __future__ import annotations

import sys
import os
import time

import numpy as np

from afmgen import abi
from afmgen.run.ensemble import simulate_many
from afmgen.run.runtime import reference_parameters, simulator
from afmgen.modelfile.types import ModelFile


def bench_ensemble(model: ModelFile, quick: bool = False, scenario: str = "nonlinear", n: int = 256,
                   steps: int = 20000, dt: float = 1e-9, integrator: str = "rk4") -> dict:
    """{single_steps_per_s, ensemble_steps_per_s (trajectory steps), speedup, bitwise,
    ...}: best of a few repeats of each (``quick``: fewer steps and repeats). The
    trajectories start from x0 with x_t perturbed by up to 1 nm and alternate the raster and
    the zero reference; ``bitwise`` is True when the final state and the peaks of every
    trajectory equal those of its single run exactly (checked on 8 of them when quick)."""
    steps = steps // 4 if quick else steps
    repeats = 2 if quick else 5
    sim, _ = simulator(model, scenario)
    opts = model.scenario(scenario).options
    limits = abi.LIMITS.vector(contact_gap=opts.contact_gap, state_bound=opts.state_bound)
    rng = np.random.default_rng(0)
    x0s = np.tile(sim.x0, (n, 1))
    x0s[:, 0:3] += rng.uniform(-1e-9, 1e-9, (n, 3))
    refs = [reference_parameters(model, "raster"), reference_parameters(model, "zero")]
    params = np.array([refs[i % 2] for i in range(n)])
    t_end = steps * dt
    single = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.run(x0s[0], 0, dt, steps, steps, integrator, params[0], limits)
        single.append(time.perf_counter() - t0)
    simulate_many(model, scenario, x0s=x0s[:2], params=params[:2], t_end=10 * dt, dt=dt, integrator=integrator)
    many, ens = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        ens = simulate_many(model, scenario, x0s=x0s, params=params, t_end=t_end, dt=dt, integrator=integrator)
        many.append(time.perf_counter() - t0)
    check = range(0, n, max(1, n // 8)) if quick else range(n)
    bitwise = True
    for lane in check:
        out = sim.run(x0s[lane], 0, dt, steps, steps, integrator, params[lane], limits)
        bitwise &= bool(np.array_equal(out["x_final"], ens.x_final[lane])
                        and np.array_equal(out["peak_abs_e1"], ens.peak_abs_e1[lane])
                        and np.array_equal(out["peak_abs_u"], ens.peak_abs_u[lane])
                        and out["peak_abs_f_ts"] == ens.peak_abs_f_ts[lane])
    single_rate = steps / min(single)
    many_rate = n * steps / min(many)
    from afmgen.run.build import ENSEMBLE_MARCH_ENV, ensemble_vector_bits  # noqa: PLC0415

    return {"scenario": scenario, "integrator": integrator, "dt": dt, "steps": steps, "n": n,
            "march": os.environ.get(ENSEMBLE_MARCH_ENV) or "native", "vector_bits": ensemble_vector_bits(),
            "single_steps_per_s": single_rate, "ensemble_steps_per_s": many_rate, "speedup": many_rate / single_rate,
            "bitwise": bitwise, "checked": len(check), "repeats": repeats}


if __name__ == "__main__":
    from afmgen.modelfile import load_model

    r = bench_ensemble(load_model(), quick="--quick" in sys.argv[1:])
    print(f"-march={r['march']} ({r['vector_bits']}-bit vectors): "
          f"{r['scenario']} {r['integrator']} dt {r['dt']:g} s, {r['steps']} steps: single {r['single_steps_per_s']:.3e} "
          f"steps/s, ensemble of {r['n']} {r['ensemble_steps_per_s']:.3e} trajectory steps/s, speed-up "
          f"{r['speedup']:.2f}x, bitwise {r['bitwise']} ({r['checked']} checked)")
