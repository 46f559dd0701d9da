"""Core speed check: the generated C loop against a numpy RK4 of the same equations.

Measures, in one run on this machine:
  1. wall time of `afmgen simulate nonlinear --reference zero --t-end 5e-3 --dt 1e-9`
     (5e6 RK4 steps) as a fresh process, build cached, median of 3;
  2. ns per RK4 step of the C loop (in-process, 5e6 steps) and of numpy (2000 steps);
and prints the ratio. Timings live here, never in tests.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

from afmgen.config import load_model
from afmgen.model import initial_state
from afmgen.numpy_loop import closed_loop, rk4
from afmgen.runtime import reference_parameters, simulator

BIN = Path(sys.executable).parent / "afmgen"


def main() -> int:
    model = load_model()
    scenario = "nonlinear"
    sim, _ = simulator(model, scenario)  # builds (or finds) the cached library
    cmd = [str(BIN), "simulate", scenario, "--reference", "zero", "--t-end", "5e-3", "--dt", "1e-9", "--quiet"]
    walls = []
    for _ in range(3):
        t = time.perf_counter()
        subprocess.run(cmd, check=True)
        walls.append(time.perf_counter() - t)
    x0 = initial_state(model.values)
    p_ref = reference_parameters(model, "zero")
    n_c = 5_000_000
    t = time.perf_counter()
    sim.run(x0, 0, 1e-9, n_c, 500, "rk4", p_ref)
    c_ns = (time.perf_counter() - t) / n_c * 1e9
    n_py = 2000
    f = closed_loop(model, scenario, p_ref)
    t = time.perf_counter()
    rk4(f, x0, 0.0, 1e-9, n_py)
    py_ns = (time.perf_counter() - t) / n_py * 1e9
    print(f"afmgen simulate {scenario} (5e6 RK4 steps, cached build): median wall {statistics.median(walls):.3f} s "
          f"(runs: {', '.join(f'{w:.3f}' for w in walls)})")
    print(f"C loop: {c_ns:.1f} ns/step; numpy RK4: {py_ns:.0f} ns/step; ratio {py_ns / c_ns:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
