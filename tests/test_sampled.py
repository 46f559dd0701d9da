"""`afmgen simulate --sampled`: the firmware controller library in the loop at its Ts.

Checked against the continuous loop (at the thesis' rate the two agree), against the
independent host harness tests/c/fw_closed_loop.c (the same plant and controller in a
loop written separately), and against the definitions of the delay, the noise and the ADC."""

import re

import numpy as np
import pytest
from conftest import ROOT, run_cli

import afmgen.run.firmware_loop as smp
from afmgen.errors import InputError, SimulationFault
from afmgen.run.runtime import simulate, write_npz
from afmgen.run.firmware_loop import Adc, simulate_sampled
from afmgen.modelfile import with_changes
from afmgen.tools import fwcheck as fc

E0 = 3e-9  # m, the initial tip error of Table 3.2 on every axis


@pytest.fixture(scope="module")
def mhz(model):
    return with_changes(model, fc.MHZ_CHANGES, "1 MHz")


@pytest.fixture(scope="module")
def nonlinear_runs(model):
    t = 1e-3
    return (simulate_sampled(model, "nonlinear", t_end=t), simulate_sampled(model, "nonlinear", t_end=t, float32=True),
            simulate(model, "nonlinear", t_end=t))


def test_thesis_rate_matches_the_continuous_run(nonlinear_runs):
    """nonlinear at Ts = dt = 1e-9 s: the sampled run's tip stays within 1e-3 of the peak
    |x_t| of the continuous run (measured: 4.1e-5), on the same rows."""
    d, _, c = nonlinear_runs
    assert np.array_equal(d.t, c.t)
    peak = np.max(np.abs(c.x_t))
    assert np.max(np.abs(d.x_t - c.x_t)) <= 1e-3 * peak
    assert np.max(np.abs(d.x_t - c.x_t)) > 0  # a zero-order hold, not the continuous law


def test_float32_matches_double_within_one_percent_of_e0(nonlinear_runs):
    d, f, _ = nonlinear_runs
    dev = np.max(np.abs(f.x_t - d.x_t))
    assert 0 < dev <= 0.01 * E0  # measured: 8.4e-8 e_0
    assert f.meta["sampled"]["precision"] == "float" and d.meta["sampled"]["precision"] == "double"


def test_driver_matches_the_independent_host_harness(model, nonlinear_runs, tmp_path):
    """tests/c/fw_closed_loop.c integrates the same plant kernel by RK4 with the same
    controllers held over each period: both precisions agree with the driver to 1e-12 of
    e_0 over 2000 samples."""
    d, f, _ = nonlinear_runs
    n, rec = 2000, 500
    cl = fc.closed_loop(fc.lib("nonlinear"), tmp_path, n, model.firmware.u_max, rec)
    rows = len(cl["t"])
    assert np.array_equal(cl["t"], d.t[:rows])
    assert np.max(np.abs(cl["x_t_d"] - d.x_t[:rows])) <= 1e-12 * E0
    # the float controller rounds its inputs to 24 bits: a last-bit difference of the two
    # plant kernels (the driver's includes the amplifier) can flip one rounding
    assert np.max(np.abs(cl["x_t_f"] - f.x_t[:rows])) <= 1e-7 * E0


@pytest.mark.parametrize("scenario", ["linear", "combined-hgo"])
def test_one_megahertz_dlqr_converges(model, mhz, scenario, tmp_path):
    """The 1 MHz option (law "dlqr", eps_h_scale 1000) converges in the loop: the tip error
    falls below 1e-12 e_0 by 2 ms (docs/firmware.md gives 1.5e-15 and 7.2e-16 of e_0), as
    in the host harness, which integrates the same 1000 plant steps per sample."""
    r = simulate_sampled(mhz, scenario, t_end=2e-3, float32=True, record_every=100)
    assert r.meta["sampled"]["Ts"] == 1e-6 and r.meta["sampled"]["plant_substeps"] == 1000
    assert np.max(np.abs(r.x_t[-1])) < 1e-12 * E0
    assert r.meta["flags"] == []
    lb = fc.variant_tree(mhz, scenario, tmp_path / scenario)
    cl = fc.closed_loop(lb, lb.folder, 2000, r.meta["u_max"], 100, substeps=1000)
    rows = len(cl["t"])
    assert np.array_equal(cl["t"], r.t[:rows])
    assert np.max(np.abs(cl["x_t_f"] - r.x_t[:rows])) <= 1e-7 * E0


def test_unstable_ts_is_refused_and_forced_runs_are_flagged_or_fault(model, tmp_path, capsys):
    """The thesis' law at Ts = 1 us (sampled radius 102.7): refused with the largest
    stable Ts (exit 2, nothing written); forced, the 10 V controller sits at its bound and
    the run is flagged as diverging (exit 5); with a range too wide to hold it back the
    state leaves the model's range and the fault is reported (exit 3)."""
    text = (ROOT / "models" / "thesis.toml").read_text()
    slow, n = re.subn(r"(?m)^Ts = 1e-9 ", "Ts = 1e-6 ", text)
    assert n == 1
    path = tmp_path / "one_us.toml"
    path.write_text(slow)
    out = tmp_path / "r.npz"
    code, _, err = run_cli(["simulate", "linear", "--sampled", "--model", path, "--t-end", "1e-4", "--out", out], capsys)
    assert code == 2 and not out.exists()
    assert err == ("afmgen: build: linear: the sampled loop at Ts = 1e-06 s is unstable (spectral radius 102.7; its "
                   "growing mode: 500 kHz (modulo the sample rate) on z); the continuous law sampled at Ts: the largest stable Ts is "
                   "7.48e-09 s (or firmware.law = \"dlqr\", a law designed at Ts); use --force to build it anyway\n")
    code, stdout, err = run_cli(["simulate", "linear", "--sampled", "--model", path, "--t-end", "1e-4", "--force"], capsys)
    assert code == 5 and "diverging: the controller sat at its bound on 0.99 of the samples" in err
    assert "forced: linear: the sampled loop at Ts = 1e-06 s is unstable" in stdout
    wide = slow.replace("u_max = 10.0                 # V       step()", "u_max = 1e9                  # V       step()")
    wide = wide.replace("\nu_max = 10.0                 # V       output range", "\nu_max = inf                  # V       output range")
    path.write_text(wide)
    code, _, err = run_cli(["simulate", "linear", "--sampled", "--model", path, "--t-end", "1e-4", "--force", "--out", out],
                           capsys)
    assert code == 3 and re.search(r"sampled simulation: (divergence|jump-to-contact)\b.* at t = \S+ s \(sample \d+\)", err)
    assert "Traceback" not in err
    data = np.load(out)  # the rows up to the fault
    assert len(data["t"]) >= 1 and np.all(np.isfinite(data["x_t"]))


def test_delay_holds_the_command_k_samples(mhz):
    r = simulate_sampled(mhz, "linear", t_end=2e-5, delay=3, record_every=1)
    held, cmd = r.extra["u_held"], r.u
    assert np.all(held[:3] == 0) and np.array_equal(held[3:], cmd[:-3])
    assert r.meta["sampled"]["delay_samples"] == 3


def test_noise_is_seeded_and_has_the_given_deviation(mhz):
    kw = dict(t_end=2e-2, noise={"x_t": 2e-11, "v_t": 0.0}, record_every=1)
    a, b = simulate_sampled(mhz, "linear", seed=7, **kw), simulate_sampled(mhz, "linear", seed=7, **kw)
    other = simulate_sampled(mhz, "linear", seed=8, **kw)
    for k, v in a.arrays().items():
        assert np.array_equal(v, b.arrays()[k]), k
    assert not np.array_equal(a.extra["y"], other.extra["y"])
    chan = a.meta["sampled"]["channels"]
    noise = a.extra["y"][:, chan.index("x_t_x")] - a.x_t[:, 0]
    assert np.std(noise) == pytest.approx(2e-11, rel=0.03)  # 20001 samples: 0.5 % standard error
    assert np.array_equal(a.extra["y"][:, chan.index("x_p_x")], a.x_p[:, 0])  # not every channel is noisy


def test_adc_quantises_position_channels(mhz):
    adc = Adc(12, 5e-9)
    r = simulate_sampled(mhz, "linear", t_end=2e-5, adc=adc, record_every=1)
    chan = r.meta["sampled"]["channels"]
    pos = [i for i, c in enumerate(chan) if c[:3] in ("x_t", "x_p")]
    codes = r.extra["y"][:, pos] / adc.lsb_m
    assert np.allclose(codes, np.round(codes), rtol=0, atol=1e-9) and np.max(np.abs(r.extra["y"][:, pos])) <= 5e-9
    x, y = r.x[:, [0, 1, 2, 6, 7, 8]], r.extra["y"][:, pos]
    inside, over = np.abs(x) < 5e-9 - adc.lsb_m, np.abs(x) > 5e-9
    assert inside.mean() > 0.9 and over.any()  # the piezotube's transient leaves the range
    assert np.max(np.abs(y - x)[inside]) <= adc.lsb_m / 2 * (1 + 1e-12)
    assert np.array_equal(y[over], np.sign(x[over]) * 5e-9)  # beyond the range: clipped to it
    vel = [i for i, c in enumerate(chan) if c[:3] in ("v_t", "v_p")]
    assert np.array_equal(r.extra["y"][:, vel], r.x[:, [3, 4, 5, 9, 10, 11]])  # velocities as measured


def test_chunking_and_npz(mhz, monkeypatch, tmp_path):
    whole = simulate_sampled(mhz, "combined-hgo", t_end=1e-4, noise={"x_t": 1e-12}, seed=1)
    monkeypatch.setattr(smp, "CHUNK_SAMPLES", 7)
    cut = simulate_sampled(mhz, "combined-hgo", t_end=1e-4, noise={"x_t": 1e-12}, seed=1)
    for k, v in whole.arrays().items():
        assert np.array_equal(v, cut.arrays()[k]), k
    assert whole.meta["peak_abs_u"] == cut.meta["peak_abs_u"]
    write_npz(whole, tmp_path / "s.npz")
    data = np.load(tmp_path / "s.npz")
    assert {"y", "u_held", "ctrl_status", "u_amp"} <= set(data) and "xhat_t" not in data
    assert data["t"][-1] == pytest.approx(1e-4)


@pytest.mark.parametrize("kwargs, message", [
    (dict(delay=-1), "--delay: must be an integer number of samples in [0, 64], got -1"),
    (dict(noise={"v_t": 1e-3}), "--noise: 'v_t' is not measured by this scenario (measured: x_t, x_p)"),
    (dict(noise={"x_t": -1.0}), "--noise: x_t must be a finite standard deviation >= 0 (SI), got -1.0"),
    (dict(adc=Adc(0, 1e-7)), "--adc: bits must be an integer in [1, 30], got 0"),
    (dict(t_end=1e-7), "--t-end: must be a finite number >= Ts = 1e-06 s, got 1e-07"),
])
def test_bad_sampled_arguments(mhz, kwargs, message):
    with pytest.raises(InputError) as info:
        simulate_sampled(mhz, "combined-hgo", **kwargs)
    assert str(info.value) == message


def test_sampled_options_need_sampled(capsys):
    code, _, err = run_cli(["simulate", "linear", "--float32"], capsys)
    assert code == 2 and err == "afmgen: --float32: applies to a sampled-data run only (add --sampled)\n"
    code, _, err = run_cli(["simulate", "linear", "--sampled", "--integrator", "euler"], capsys)
    assert code == 2 and err.startswith("afmgen: --integrator: not used with --sampled")


def test_fault_carries_time_and_state(model):
    x_close = with_changes(model, {("initial", "x_t"): (3e-9, 3e-9, -1.45e-9), ("amplifier", "u_max"): float("inf"),
                                   ("firmware", "u_max"): 1e9}, "near the sample, unbounded")
    with pytest.raises(SimulationFault) as info:
        simulate_sampled(x_close, "nonlinear", t_end=1e-6)
    fault = info.value.result.meta["fault"]
    assert "jump-to-contact" in str(info.value) and fault["t"] > 0 and len(fault["state"]) == 12
