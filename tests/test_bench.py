"""The benchmark's alternatives compute the same thing (no timings here)."""

import ctypes

import numpy as np
import pytest

from afmgen.tools import bench
from conftest import OUTPUT_FEEDBACK, STATE_FEEDBACK


@pytest.mark.parametrize("scenario", STATE_FEEDBACK)
def test_handwritten_c_equals_generated_loop(model, scenario, tmp_path):
    """bench/handwritten.c (written by hand from (2.2), (2.4) and the affine law of
    design.json) and the generated RK4 loop agree over 3000 steps."""
    case = bench._Case(model, scenario)
    lib = bench._handwritten_lib(tmp_path)
    par, K = bench._hw_params(case)
    D = ctypes.POINTER(ctypes.c_double)
    x = case.x0.copy()
    assert lib.hw_simulate(par.ctypes.data_as(D), K.ctypes.data_as(D), x.ctypes.data_as(D), case.dt, 3000) == 0
    want = case.run_c("rk4", case.dt, 3000)
    scale = np.repeat(np.max(np.abs(want.reshape(4, 3)), axis=1), 3)
    assert np.max(np.abs(x - want) / scale) < 1e-10


def test_casadi_step_equals_generated_loop(model):
    case = bench._Case(model, "nonlinear")
    step = bench._casadi_step(case)
    x = case.x0
    for k in range(200):
        x = step(x, k * case.dt)
    want = case.run_c("rk4", case.dt, 200)
    scale = np.repeat(np.max(np.abs(want.reshape(4, 3)), axis=1), 3)
    assert np.max(np.abs(np.array(x).ravel() - want) / scale) < 1e-12


def test_render_marks_rows_that_did_not_run():
    results = {
        "machine": {"cpu": "cpu", "cores": 2, "platform": "p", "python": "3", "numpy": "n", "scipy": "s", "casadi": "c", "cc": "cc", "cflags": "-O2"},
        "quick": True, "repeats": 1,
        "scenarios": [{"scenario": "x", "dt": 1e-9, "default_integrator": "rk4",
                       "build": {"generate_s": 0.1, "compile_s": 0.2, "cached_rebuild_s": 0.001},
                       "rows": [{"method": "m", "note": "unstable at dt"}]}],
    }
    text = bench.render(results)
    assert "| m | | | | | | | | unstable at dt |" in text


@pytest.mark.parametrize("scenario", OUTPUT_FEEDBACK)
def test_numpy_output_feedback_loop_equals_generated(model, scenario):
    """The numpy closed loop with observer and saturation (written from the same
    observer functions and the law as written, not collapsed) matches the generated RHS
    at random states, and the generated RK4 loop over 500 steps at a stable step."""
    from afmgen.run.numpy_loop import closed_loop, rk4

    case = bench._Case(model, scenario)
    f = closed_loop(model, scenario, case.p)
    rng = np.random.default_rng(5)
    for _ in range(20):
        w = case.x0 + rng.standard_normal(case.x0.size) * np.abs(case.x0).max() * 0.1
        w[12:] = rng.standard_normal(case.x0.size - 12) * 1e-9
        want = case.sim.rhs(0.0, w, case.p)
        assert np.allclose(f(0.0, w), want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    dt = 5e-11
    x_np = rk4(f, case.x0, 0.0, dt, 500)
    x_c = case.run_c("rk4", dt, 500)
    scale = np.repeat(np.max(np.abs(x_c[:12].reshape(4, 3)), axis=1), 3)
    assert np.max(np.abs(x_np[:12] - x_c[:12]) / scale) < 1e-8


def test_import_seconds_adds_the_top_level_imports():
    report = ("import time: self [us] | cumulative | imported package\n"
              "import time:       100 |        150 |   afmgen.errors\n"
              "import time:       200 |       1000 | afmgen\n"
              "import time:        50 |       2500 | numpy\n"
              "something else on stderr\n")
    assert bench.import_seconds(report) == pytest.approx(3500e-6)


def test_render_first_run_lists_both_runs_and_the_goal():
    row = {"command": "afmgen simulate x", "peer": "peer p", "ours": {"wall_s": 0.2, "import_s": 0.1},
           "theirs": {"wall_s": 2.0, "import_s": 1.0}, "speedup": 10.0, "goal": 5.0}
    text = "\n".join(bench.render_first_run({"rows": [row], "repeats": 3, "python_s": 0.02}))
    assert "| `afmgen simulate x` | 0.200 | 0.100 | peer p | 2.000 | 1.000 | 10.0x (5x) |" in text
