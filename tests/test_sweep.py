"""afmgen sweep: a sweep point is the direct simulation of its variant, bit for bit; the
local pool and a Dask LocalCluster give the same dataset; faulted runs are results; an
interrupted sweep resumed, and a sweep that lost a worker, give the dataset of an
uninterrupted one; bad sweep files exit 2 with one line and write nothing.

The 400-run acceptance sweep uses 2e-5 s runs here (the 1 ms version runs in
``make bench``)."""

import os
import signal

import numpy as np
import pytest

from conftest import run_cli

from afmgen.design.description import describe
from afmgen.physics.model import initial_state
from afmgen.run.build import cache_key
from afmgen.run.derived import cache_root
from afmgen.run.metrics import composite_cost, settling_time
from afmgen.run.runtime import simulate
from afmgen.modelfile.schema import with_changes
from afmgen.sweep import load, parse_sweep, run_sweep
from afmgen.sweep.engine import plan
from afmgen.sweep.worker import _variant

# 20 x 20 initial tip positions (height above z_b x lateral offset): run-time parameters,
# one library; the lowest height faults.
GRID_400 = """
scenarios = ["nonlinear"]
[run]
t_end = 2e-5
[parameters.height]
key = "initial.x_t.z"
range = { start = -1.45e-9, stop = 3e-9, num = 20 }
[parameters.lateral]
key = "initial.x_t.x"
range = { start = 0.0, stop = 9.5e-9, step = 5e-10 }
"""


@pytest.fixture(scope="module")
def reference_400(tmp_path_factory):
    sweep = parse_sweep(GRID_400, "grid400.toml")
    out = tmp_path_factory.mktemp("ref400")
    outcome = run_sweep(sweep, out, workers=2)
    return sweep, load(out), outcome


def test_400_runs_local_default(reference_400):
    sweep, ds, outcome = reference_400
    assert ds["status"].shape == (1, 20, 20) and sweep.size == 400
    assert bool(ds["done"].all()) and outcome.written == 400
    # integrated to its tolerance, every start recovers: the lowest heights are thrown ~70 nm up by
    # the repulsion and come back (a fixed rk4 step of 1 ns is unstable there and reported a divergence)
    assert int((ds["status"].values > 0).sum()) == 0
    low = float(ds["peak_abs_e1"].values[0, 0, 0, 2])
    assert 6e-8 < low < 8e-8
    # the lowest, lateral-0 point against the direct run
    h, lat = float(ds["height"][0]), float(ds["lateral"][0])
    model = sweep.model
    full = with_changes(model, {("initial", "x_t"): (lat, 3e-9, h)}, "direct")
    res = simulate(full, "nonlinear", t_end=2e-5, record_every=sweep.record_every_for("nonlinear"))
    assert list(ds["peak_abs_e1"].values[0, 0, 0]) == res.meta["peak_abs_e1"]


def test_400_runs_dask_local_cluster_identical(reference_400, tmp_path):
    sweep, ds, _ = reference_400
    run_sweep(sweep, tmp_path, scheduler="local:2")
    assert load(tmp_path).identical(ds)
    assert (tmp_path / "sweep.csv").read_text().count("\n") == 401


def test_point_equals_direct_simulation(tmp_path, model):
    text = """
scenarios = ["nonlinear"]
[run]
t_end = 1e-4
[parameters.A_H]
key = "plant.A_H"
relative = true
values = [0.5, 2.0]
[parameters.height]
key = "initial.x_t.z"
values = [-1.2e-9, 1e-9, 3e-9]
"""
    sweep = parse_sweep(text, "point.toml")
    run_sweep(sweep, tmp_path, workers=2)
    ds = load(tmp_path)
    assert ds["plant.A_H" if "plant.A_H" in ds else "A_H"].attrs["relative"] == 1
    rec = sweep.record_every_for("nonlinear")
    for a, scale in enumerate((0.5, 2.0)):
        for b, h in enumerate((-1.2e-9, 1e-9, 3e-9)):
            variant = with_changes(model, {("plant", "A_H"): scale * model.plant.A_H,
                                           ("initial", "x_t"): (3e-9, 3e-9, h)}, "direct")
            at = (0, a, b)
            res = simulate(variant, "nonlinear", t_end=1e-4, record_every=rec)
            assert int(ds["status"].values[at]) == 0
            assert list(ds["peak_abs_e1"].values[at]) == res.meta["peak_abs_e1"]
            assert list(ds["peak_abs_u"].values[at]) == res.meta["peak_abs_u"]
            assert list(ds["final_abs_e1"].values[at]) == np.abs(res.e1[-1]).tolist()
            assert list(ds["settling_time"].values[at]) == [settling_time(res.t, res.e1[:, k]) for k in range(3)]
            assert float(ds["J_c"].values[at]) == composite_cost(variant, res)[0]
            assert np.array_equal(res.x[0, :12], initial_state(variant))
    # one batch per build variant: the two A_H values, each with both heights. The runs
    # are short, so the workers compiled the variants unoptimised, and the direct runs
    # above (optimised builds, made after the sweep) equal them bit for bit.
    batches = plan(sweep, range(6), workers=2)
    assert sorted(len(b.runs) for b in batches) == [3, 3] and len({b.build for b in batches}) == 2
    assert all(b.quick_build for b in batches)
    for b in batches:  # and the workers' libraries are the unoptimised ones
        desc = describe(_variant(sweep.model, b.build, b.label), b.scenario)
        assert (cache_root() / cache_key(desc, quick=True) / "lib.so").is_file()
        assert "-O0" in (cache_root() / cache_key(desc, quick=True) / "build.json").read_text()


def test_interrupted_then_resumed_equals_uninterrupted(reference_400, tmp_path, capsys):
    sweep, ds, _ = reference_400
    calls = []

    def stop(outcome, ex):
        calls.append(outcome.written)
        if len(calls) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(sweep, tmp_path, workers=2, on_batch=stop)
    part = load(tmp_path)
    stored = int(part["done"].sum())
    assert stored == calls[-1] and 0 < stored < 400
    # what is stored is final: equal to the uninterrupted values
    done = part["done"].values
    assert np.array_equal(part["status"].values[done], ds["status"].values[done])
    assert "not-run" in (tmp_path / "sweep.csv").read_text()
    code, _, err = run_cli(["sweep", tmp_path / "sweep.toml", "--out", tmp_path], capsys)
    assert code == 2 and "--resume" in err and err.count("\n") == 1
    outcome = run_sweep(sweep, tmp_path, workers=2, resume=True)
    assert outcome.already == stored and outcome.written == 400 - stored
    assert load(tmp_path).identical(ds)


@pytest.mark.parametrize("executor", [{"scheduler": "local:2"}, {"workers": 2}], ids=["LocalCluster", "local pool"])
def test_killed_worker_loses_nothing(reference_400, tmp_path, executor):
    sweep, ds, _ = reference_400
    killed = []

    def kill_one(outcome, ex):
        if not killed:
            pid = ex.worker_pids()[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    outcome = run_sweep(sweep, tmp_path, on_batch=kill_one, **executor)
    assert killed and outcome.written == 400
    assert load(tmp_path).identical(ds)


def test_monte_carlo_draws_and_plots(tmp_path, capsys):
    text = """
scenarios = ["nonlinear", "linear"]
[run]
t_end = 2e-5
[monte_carlo]
samples = 12
seed = 7
[parameters.height]
key = "initial.x_t.z"
distribution = { kind = "normal", mean = 3e-9, std = 3e-10 }
[parameters.speed]
key = "initial.v_t.z"
distribution = { kind = "uniform", low = -1e-4, high = 1e-4 }
"""
    f = tmp_path / "mc.toml"
    f.write_text(text)
    code, out, err = run_cli(["sweep", f, "--out", tmp_path / "mc", "--plot"], capsys)
    assert code == 0, err
    ds = load(tmp_path / "mc")
    seqs = np.random.SeedSequence(7).spawn(2)
    assert np.array_equal(ds["height"].values, np.random.default_rng(seqs[0]).normal(3e-9, 3e-10, 12))
    assert np.array_equal(ds["speed"].values, np.random.default_rng(seqs[1]).uniform(-1e-4, 1e-4, 12))
    assert ds["status"].dims == ("scenario", "run") and ds["peak_abs_e1"].attrs["units"] == "m"
    assert (tmp_path / "mc" / "figures" / "histograms.png").stat().st_size > 10_000
    code, out, _ = run_cli(["plot", tmp_path / "mc"], capsys)
    assert code == 0 and "histograms.png" in out


BAD = [
    ('[parameters.X]\nkey = "plant.A_X"\nvalues = [1]', "parameters.X.key: unknown model-file key 'plant.A_X'"),
    ('[parameters.X]\nkey = "plant.A_H"\nrange = { start = 1e-19, stop = 2e-19, num = 0 }', "parameters.X.range.num: is 0: the range is empty"),
    ('[parameters.X]\nkey = "plant.A_H"\nrange = { start = 2e-19, stop = 1e-19, step = 1e-20 }', "parameters.X.range: is empty"),
    ('[parameters.X]\nkey = "plant.A_H"\nvalues = []', "parameters.X.values: is empty"),
    ('[monte_carlo]\nsamples = 3\nseed = 1\n[parameters.X]\nkey = "plant.A_H"\ndistribution = { kind = "gamma", mean = 1, std = 1 }',
     "parameters.X.distribution.kind: must be one of uniform, log-uniform, normal"),
    ('[monte_carlo]\nsamples = 3\nseed = 1\n[parameters.X]\nkey = "plant.A_H"\ndistribution = { kind = "normal", mean = 1e-19, std = -1 }',
     "parameters.X.distribution.std: must be > 0"),
    ('[monte_carlo]\nsamples = 3\nseed = 1\n[parameters.X]\nkey = "plant.A_H"\nvalues = [1e-19]', "parameters.X: conflicting dimensions"),
    ('[parameters.X]\nkey = "plant.k_p"\nvalues = [1e6]\n[parameters.Y]\nkey = "plant.k_p.z"\nvalues = [2e6]',
     "parameters.Y: conflicting dimensions: sets 'plant.k_p.z', which parameters.X sets too"),
    ('[parameters.axis]\nkey = "plant.A_H"\nvalues = [1e-19]', "parameters.axis: conflicting dimensions"),
    ('[parameters.X]\nkey = "plant.A_H"\nvalues = [-1e-19]', "parameters.X: value -1e-19: plant.A_H: must be a finite number > 0"),
]


@pytest.mark.parametrize("body,message", BAD, ids=[m.split(":")[0] + str(i) for i, (_, m) in enumerate(BAD)])
def test_bad_sweep_files_exit_2_write_nothing(tmp_path, capsys, body, message):
    f = tmp_path / "bad.toml"
    f.write_text('scenarios = ["nonlinear"]\n[run]\nt_end = 1e-5\n' + body + "\n")
    out = tmp_path / "out"
    code, stdout, err = run_cli(["sweep", f, "--out", out], capsys)
    assert code == 2 and stdout == ""
    assert err.count("\n") == 1 and err.startswith(f"afmgen: bad.toml: {message}"), err
    assert not out.exists()


def test_unreachable_scheduler_exit_2_write_nothing(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('scenarios = ["nonlinear"]\n[run]\nt_end = 1e-5\n[parameters.h]\nkey = "initial.x_t.z"\nvalues = [3e-9]\n')
    out = tmp_path / "out"
    code, _, err = run_cli(["sweep", f, "--out", out, "--scheduler", "tcp://127.0.0.1:9"], capsys)
    assert code == 2 and err.count("\n") == 1 and "--scheduler: cannot reach a Dask scheduler at 'tcp://127.0.0.1:9'" in err
    assert not out.exists()


def test_auto_over_an_observer_scenario_is_refused(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text('scenarios = ["nonlinear", "combined-hgo"]\n[run]\nt_end = 1e-5\nintegrator = "auto"\n'
                 '[parameters.X]\nkey = "plant.A_H"\nvalues = [1e-19]\n')
    code, stdout, err = run_cli(["sweep", f, "--out", tmp_path / "out"], capsys)
    assert code == 2 and stdout == "" and not (tmp_path / "out").exists()
    assert err == ("afmgen: bad.toml: run.integrator: auto is for state-feedback loops; combined-hgo has an observer "
                   "(use etd3)\n"), err


AXIS_SWEEP = """
scenarios = ["nonlinear"]
[run]
t_end = 5e-4
[parameters.A_H]
key = "plant.A_H"
relative = true
values = [0.5, 4.0]
[parameters.height]
key = "initial.x_t.z"
values = [1e-9, 3e-9]
"""


def test_plot_axis_z_shows_the_z_values(tmp_path, capsys):
    from afmgen.cli import sweep as cli_sweep
    from afmgen.sweep import plot

    assert cli_sweep.AXIS_CHOICES == plot.AXIS_CHOICES
    f = tmp_path / "axis.toml"
    f.write_text(AXIS_SWEEP)
    out = tmp_path / "axis"
    code, printed, err = run_cli(["sweep", f, "--out", out, "--plot", "--axis", "z"], capsys)
    assert code == 0, err
    assert f"wrote {out / 'figures' / 'maps_A_H_height_z.png'}" in printed
    assert (out / "figures" / "maps_A_H_height_z.png").stat().st_size > 10_000
    assert not (out / "figures" / "maps_A_H_height.png").exists()
    ds = load(out)
    st = ds["settling_time"].values[0]  # (A_H, height, axis) [s]
    # x and y start 3 nm off and settle alike everywhere, so the largest axis hides z
    assert np.all(st[..., 2] < st[..., 0]) and np.ptp(st[..., 0]) == 0 and np.ptp(st[..., 2]) > 1e-5
    for axis, k in (("z", 2), ("x", 0), ("max", None)):
        fig, name = plot.draw(ds, axis)
        assert name == ("maps_A_H_height.png" if axis == "max" else f"maps_A_H_height_{axis}.png")
        panels = {a.get_title(): a for a in fig.axes if a.get_title()}
        for metric, scale, unit in (("settling time", 1e6, "µs"), ("peak abs e1", 1e9, "nm")):
            what = f"{metric}, {axis} axis" if k is not None else f"max over axes of {metric}"
            (title,) = [t for t in panels if t.endswith(f"{what} [{unit}]")]
            var = ds[metric.replace(" ", "_")].values[0]
            want = (var[..., k] if k is not None else var.max(axis=-1)) * scale
            if title.startswith("nonlinear: log10 "):
                want = np.log10(want)
            (mesh,) = panels[title].collections
            assert np.allclose(np.asarray(mesh.get_array()).reshape(want.shape), want, rtol=1e-12, atol=0), (axis, metric)
        assert f"per-axis metrics: {'max over x, y, z' if axis == 'max' else axis + ' axis'}" in fig.texts[0].get_text()
    code, printed, _ = run_cli(["plot", out], capsys)  # the default view: the largest axis, as before
    assert code == 0 and "maps_A_H_height.png" in printed
