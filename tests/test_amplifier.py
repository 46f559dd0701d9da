"""The amplifier between the controller's command and the piezotube ([amplifier]): its
range clips every simulation, its optional bandwidth and slew limit shape the applied
voltage, its saturated steps are counted per axis and flagged, and a raster it cannot
drive is refused before the run. Checked against the plain numpy loop (a second
implementation of the same loop), closed forms, and counts taken from the rows."""

import math

import numpy as np
import pytest
from conftest import ROOT, run_cli

from afmgen.errors import InputError
from afmgen.run.numpy_loop import closed_loop, rk4
from afmgen.run.runtime import reference_parameters, simulate
from afmgen.modelfile import parse_model, with_changes

TEXT = (ROOT / "models" / "thesis.toml").read_text()


def _clipped(model, u_max, **more):
    changes = {("amplifier", "u_max"): u_max, **{("amplifier", k): v for k, v in more.items()}}
    return with_changes(model, changes, f"amplifier {u_max} V {sorted(more)}")


def test_thesis_runs_stay_inside_the_default_range(model):
    """The default 10 V range changes no thesis run: the peak |u| of every scenario stays
    below it, so the clip is the identity there (tests/test_fingerprints.py checks that
    the results are bit-identical to the unbounded loop's)."""
    for sc in model.scenarios:
        r = simulate(model, sc, reference="raster", t_end=2e-4)
        assert max(r.meta["peak_abs_u"]) < model.amplifier.u_max[0]
        assert r.meta["amplifier_saturated_steps"] == [0, 0, 0] and r.meta["flags"] == []


@pytest.mark.parametrize("scenario", ["nonlinear", "pd"])
def test_static_range_matches_the_numpy_loop(model, scenario):
    """A 0.5 V range clips the thesis' transient; the generated C loop and the numpy loop
    (np.clip of the command) agree, the applied voltage never leaves the range, and the
    counted steps equal the rows whose command is beyond it (every step a row)."""
    var = _clipped(model, 0.5)
    n, dt = 4000, var.scenarios[scenario].options.dt
    r = simulate(var, scenario, t_end=n * dt, record_every=1, integrator="rk4")
    f = closed_loop(var, scenario, reference_parameters(var, "zero", np.array(r.meta["u_max"] or [np.inf] * 3)))
    want = rk4(f, r.x[0], 0.0, dt, n)
    assert np.max(np.abs(r.x[-1] - want) / (np.abs(want) + 1e-9 * np.abs(want).max())) < 1e-10
    assert np.max(np.abs(r.u_amp)) <= 0.5
    beyond = np.sum(np.abs(r.u) > 0.5, axis=0)
    assert beyond.max() > 0 and r.meta["amplifier_saturated_steps"] == beyond.tolist()
    unbounded = simulate(model, scenario, t_end=n * dt, record_every=1, integrator="rk4")
    assert np.max(np.abs(unbounded.u)) > 0.5  # the range did change this run


def test_first_order_bandwidth_and_slew_closed_forms(model):
    """The amplifier kernel alone: a step of the command gives u_a = U (1 - exp(-2 pi f t))
    with a bandwidth; with a slew limit S the output first rises at exactly S."""
    from afmgen.design.description import describe

    f_c, slew, U = 1e5, 2e5, 1.0
    var = _clipped(model, 10.0, bandwidth=f_c)
    fn = describe(var, "nonlinear").loop.functions["plant_amp"]
    xa = np.zeros(15)
    u, u_amp = np.array([U, 0.0, 0.0]), np.full(3, 10.0)
    h, n = 1e-8, 500
    for _ in range(n):  # RK4 on the kernel
        k1 = np.array(fn(xa, u, u_amp)).ravel()
        k2 = np.array(fn(xa + h / 2 * k1, u, u_amp)).ravel()
        k3 = np.array(fn(xa + h / 2 * k2, u, u_amp)).ravel()
        k4 = np.array(fn(xa + h * k3, u, u_amp)).ravel()
        xa = xa + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert xa[12] == pytest.approx(U * (1 - math.exp(-2 * math.pi * f_c * n * h)), rel=1e-9)
    slewed = _clipped(model, 10.0, bandwidth=f_c, slew_rate=slew)
    fs = describe(slewed, "nonlinear").loop.functions["plant_amp"]
    rate = np.array(fs(np.zeros(15), u, u_amp)).ravel()[12]
    assert rate == slew and 2 * math.pi * f_c * U > slew  # the lag alone would ask 6.3e5 V/s


def test_bandwidth_and_slew_match_the_numpy_loop(model):
    """With a 100 kHz bandwidth and a 2e5 V/s slew limit the loop has three more states
    (the amplifier's output); the C loop and the numpy loop agree, and the slew-limited
    steps counted by the C loop equal those of the rows."""
    var = _clipped(model, 10.0, bandwidth=1e5, slew_rate=2e5)
    n, dt = 3000, 1e-9
    r = simulate(var, "nonlinear", t_end=n * dt, record_every=1, integrator="rk4")
    assert r.x.shape[1] == 15 and np.all(r.x[0, 12:] == 0)
    f = closed_loop(var, "nonlinear", reference_parameters(var, "zero"))
    want = rk4(f, r.x[0], 0.0, dt, n)
    assert np.max(np.abs(r.x[-1] - want) / (np.abs(want) + 1e-12 * np.abs(want).max())) < 1e-11
    omega = 2 * np.pi * 1e5
    u_in = np.clip(r.u, -10, 10)
    limited = np.sum(np.abs(omega * (u_in - r.x[:, 12:15])) > 2e5, axis=0)
    assert limited.max() > 0 and r.meta["slew_limited_steps"] == limited.tolist()
    assert np.all(np.abs(np.diff(r.x[:, 12:15], axis=0)) <= 2e5 * dt * (1 + 1e-9))  # never faster than the limit


def test_saturation_is_flagged_in_meta_summary_and_exit_code(tmp_path, capsys):
    """A range of 0.5 V with no allowed saturated fraction: the run is flagged in meta, in
    the summary, and `afmgen simulate` exits 5 (the npz is written, it is what happened)."""
    text = TEXT.replace("\nu_max = 10.0                 # V       output range", "\nu_max = 0.5                  # V       output range")
    text = text.replace("max_saturated_fraction = 0.01", "max_saturated_fraction = 0.0")
    path = tmp_path / "weak_amplifier.toml"
    path.write_text(text)
    out = tmp_path / "r.npz"
    code, stdout, err = run_cli(["simulate", "nonlinear", "--model", path, "--t-end", "1e-5", "--out", out], capsys)
    assert code == 5, err
    assert "FLAGGED the command was beyond the amplifier's range on a fraction x " in stdout
    assert err.count("afmgen: flagged: ") == 1 and "Traceback" not in err
    data = np.load(out)
    assert np.max(np.abs(data["u_amp"])) <= 0.5 < np.max(np.abs(data["u"]))


def test_too_fast_scan_is_refused_with_the_voltage_it_needs(tmp_path, capsys):
    """line_period 2 us at amplitude 0.5 um: the triangle moves at v = 4 A / T = 1 m/s, so
    holding x_p = A at that speed needs (k_p A + c_p v) / T = (3 + 150) / 10 = 15.3 V,
    beyond the 10 V range; the shortest period is 4 A c_p / (T u_max - k_p A) = 3.09 us."""
    text = TEXT.replace("amplitude_x = 5e-9 ", "amplitude_x = 5e-7 ").replace("line_period = 1e-3 ", "line_period = 2e-6 ")
    path = tmp_path / "fast.toml"
    path.write_text(text)
    out = tmp_path / "r.npz"
    code, _, err = run_cli(["simulate", "linear", "--model", path, "--reference", "raster", "--out", out], capsys)
    assert code == 2 and not out.exists()
    assert err == ("afmgen: reference.raster: line_period = 2e-06 s with amplitude_x = 5e-07 m needs at least 15.3 V "
                   "on x ((k_p A + c_p 4 A/line_period)/T), beyond amplifier.u_max = 10 V; use line_period >= 3.09e-06 s "
                   "or a smaller amplitude_x\n")
    need = (6e6 * 5e-7 + 150 * 4 * 5e-7 / 3.0928e-6) / 10
    assert need == pytest.approx(10.0, rel=1e-4)  # the printed period is where the need meets the range
    code, _, err = run_cli(["simulate", "linear", "--model", path, "--t-end", "1e-5"], capsys)
    assert code == 0, err  # the zero reference does not scan


@pytest.mark.parametrize("old, new, message", [
    ("# bandwidth = 1e5 ", "slew_rate = 1e6 #", "amplifier.slew_rate: needs amplifier.bandwidth (the slew limit bounds "
     "the rate of the first-order amplifier's output)"),
    ("u_max = 10.0                 # V       output range", "u_max = 0.0  # V       output range",
     "amplifier.u_max: must be a number > 0 (inf: unbounded) [V], got 0.0"),
    ("u_max = 10.0                 # V       output range", "u_max = 1e5  # V       output range",
     "amplifier.u_max: 100000 V is outside the plausible amplifier output range in [0.001, 10000] V: given in mV? "
     "100000 mV = 100 V"),
    ("# bandwidth = 1e5 ", "bandwidth = 100 #", None),
    ("# bandwidth = 1e5 ", "bandwidth = 1e12 #", "amplifier.bandwidth: 1e+12 Hz is outside the plausible amplifier "
     "bandwidth in [1, 1e+09] Hz: Hz expected"),
    ("max_saturated_fraction = 0.01", "max_saturated_fraction = 2", "amplifier.max_saturated_fraction: must be a "
     "number in [0, 1] [1], got 2"),
])
def test_amplifier_section_is_validated(old, new, message):
    assert old in TEXT
    text = TEXT.replace(old, new, 1)
    if message is None:
        assert parse_model(text, "a.toml").amplifier.bandwidth == (100.0, 100.0, 100.0)
        return
    with pytest.raises(InputError) as info:
        parse_model(text, "a.toml")
    assert str(info.value) == f"a.toml: {message}"


def test_unbounded_amplifier_is_explicit():
    text = TEXT.replace("\nu_max = 10.0                 # V       output range", "\nu_max = inf                  # V       output range")
    m = parse_model(text, "inf.toml")
    assert m.amplifier.u_max == (math.inf,) * 3 and m.amplifier.bandwidth is None
    assert "[amplifier]" in TEXT and "amplifier" in m.parameters()
