"""Model-file validation and the command line's contract (exit codes, one-line errors)."""

import subprocess
import sys

import numpy as np
import pytest

from afmgen.modelfile.schema import load_model, parse_model
from afmgen.errors import InputError
from afmgen.paths import DEFAULT_MODEL
from conftest import run_cli

TEXT = DEFAULT_MODEL.read_text()


def _with(old, new):
    assert old in TEXT, old
    return TEXT.replace(old, new, 1)


BAD = [
    (_with("m_t = 2e-12 ", "m_t = -2e-12 "), "bad.toml: plant.m_t: must be a finite number > 0 [kg], got -2e-12"),
    (_with("m_t = 2e-12 ", "m_t = nan "), "bad.toml: plant.m_t: must be a finite number > 0 [kg], got nan"),
    (_with("m_t = 2e-12 ", 'm_t = "heavy" '), "bad.toml: plant.m_t: must be a finite number > 0 [kg], got 'heavy'"),
    (_with("m_t = 2e-12 ", "m_tip = 2e-12 "), "bad.toml: plant.m_tip: unknown key (allowed: m_t, m_p, k_t_star, k_p, c_t, c_p, T, r_t, A_H, R_H, epsilon)"),
    (_with("k_p = 6e6 ", "k_p = [6e6, 6e6] "), "bad.toml: plant.k_p: must be one number or a list of 3 [x, y, z], got 2 values"),
    (_with("k_p = 6e6 ", "k_p = [6e6, 0, 6e6] "), "bad.toml: plant.k_p[1]: must be a finite number > 0 [N/m], got 0"),
    (_with("epsilon = 0.1 ", "epsilon = 1.5 "), "bad.toml: plant.epsilon: must be a number in (0, 1) [1], got 1.5"),
    (_with("c_p = 150.0 ", "c_p = -150.0 "), "bad.toml: plant.c_p: must be a finite number >= 0 [N s/m], got -150.0"),
    (_with("r_t = 150e-9 ", ""), "bad.toml: plant.r_t: missing key"),
    (_with('integrator = "etd3"', 'integrator = "rk45"'), "bad.toml: simulation.integrator: must be one of 'euler', 'heun', 'rk4', 'dopri5', 'imex', 'dopri54', 'etd3', 'auto', got 'rk45'"),
    (_with("rtol = 3e-8 ", "rtol = 1e-20 "), "bad.toml: simulation.rtol: must be in [1e-13, 1) (below it the error estimate is double-precision round-off), got 1e-20"),
    (_with('linear = { controller = "linear", rtol = 1e-7 }', 'linear = { controller = "linear", rtol = 0 }'),
     "bad.toml: scenarios.linear.rtol: must be in [1e-13, 1) (below it the error estimate is double-precision round-off), got 0.0"),
    (_with('integrator = "etd3"          #', 'integrator = "auto"          #'),
     "bad.toml: simulation.integrator: auto is for state-feedback loops, and scenario 'combined-hgo' has an observer; "
     "set its own integrator (e.g. 'etd3')"),
    (_with('observer = "combined" }', 'observer = "combined", integrator = "auto" }'),
     "bad.toml: scenarios.combined-hgo.integrator: auto is for state-feedback loops (dopri54's stability bound on an "
     "observer loop is far below etd3's steps); use 'etd3'"),
    (_with("record_every = 500", "record_every = 0"), "bad.toml: simulation.record_every: must be an integer >= 1, got 0"),
    (_with("dt = 1e-9 ", "dt = 1.0 "), "bad.toml: simulation.dt: must be <= simulation.t_end (0.005 s), got 1.0"),
    (_with('composite = "derived"', 'composite = "guess"'), "bad.toml: controller.linear.composite: must be one of 'derived', 'printed', got 'guess'"),
    (_with("r = 1e-4 ", "r = 0 "), "bad.toml: controller.linear.r: must be a finite number > 0 (the weight matrices must be positive definite) [V^-2], got 0"),
    (_with('pd = { controller = "pd", integrator = "auto", rtol = 1e-6 }', 'pd = { controller = "pid" }'), "bad.toml: scenarios.pd.controller: must be one of 'linear', 'nonlinear', 'pd', got 'pid'"),
    (TEXT + "\n[extra]\nx = 1\n", "bad.toml: extra: unknown key (allowed: plant, initial, observer, output_feedback, controller, reference, simulation, firmware, amplifier, scan, verify, scenarios)"),
    ("m_t = = 2", None),
    (_with('eps_h = 1e-10 ', 'eps_h = 0.0 '),
     'bad.toml: observer.combined.eps_h: must be a number in (0, 1) [1], got 0.0'),
    (_with('eps_h = 1e-7 ', 'eps_h = 1.5 '),
     'bad.toml: observer.cascaded.eps_h: must be a number in (0, 1) [1], got 1.5'),
    (_with('rho = 1.2 ', 'rho = 1.0 '),
     'bad.toml: observer.cascaded.rho: must be a finite number > 1 [1], got 1.0'),
    (_with('alpha = [3.0, 2.0]', 'alpha = [-3.0, 2.0]'),
     'bad.toml: observer.combined.alpha: must be a list of 2 coefficients making s^2 + c_1 s + c_2 Hurwitz, got [-3.0, 2.0]'),
    (_with('beta = [6.0, 11.0, 6.0]      # 1       tip EHGO', 'beta = [1.0, 1.0, 5.0]      # 1       tip EHGO'),
     'bad.toml: observer.combined.beta: must be a list of 3 coefficients making s^3 + c_1 s^2 + c_2 s + c_3 Hurwitz, got [1.0, 1.0, 5.0]'),
    (_with('alpha = [6.0, 11.0, 6.0]', 'alpha = [6.0, 11.0]'),
     'bad.toml: observer.cascaded.alpha: must be a list of 3 coefficients making s^3 + c_1 s^2 + c_2 s + c_3 Hurwitz, got [6.0, 11.0]'),
    (_with('literal = false              # true: (5.9)', 'literal = "no"              # true: (5.9)'),
     "bad.toml: observer.combined.literal: must be true or false, got 'no'"),
    (_with('saturation_margin = 1.2 ', 'saturation_margin = 0.9 '),
     'bad.toml: output_feedback.saturation_margin: must be a finite number > 1 [1], got 0.9'),
    (_with('saturation_source = "nonlinear"', 'saturation_source = "combined-hgo"'),
     "bad.toml: output_feedback.saturation_source: must name a state-feedback scenario (linear, nonlinear, pd), got 'combined-hgo'"),
    (_with('cascaded-ehgo = { controller = "nonlinear", observer = "cascaded", integrator = "rk4", dt = 2e-9, Ts = 2e-13 }', 'cascaded-ehgo = { controller = "nonlinear", observer = "cascaded", integrator = "rk4", dt = -2e-9, Ts = 2e-13 }'),
     'bad.toml: scenarios.cascaded-ehgo.dt: must be a finite number > 0 [s], got -2e-09'),
    (_with('combined-hgo = { controller = "nonlinear", observer = "combined" }', 'combined-hgo = { controller = "nonlinear", observer = "kalman" }'),
     "bad.toml: scenarios.combined-hgo.observer: must be one of 'combined', 'cascaded', got 'kalman'"),
    (_with('pd = { controller = "pd", integrator = "auto", rtol = 1e-6 }', 'pd = { controller = "pd", gains = 1 }'),
     'bad.toml: scenarios.pd.gains: unknown key (allowed: controller, observer, integrator, dt, Ts, rtol, atol)'),
    (_with('law = "thesis" ', 'law = "kalman" '),
     "bad.toml: firmware.law: must be one of 'thesis', 'dlqr', got 'kalman'"),
    (_with('pd = { controller = "pd", integrator = "auto", rtol = 1e-6 }', 'pd = { controller = "pd", Ts = 0 }'),
     'bad.toml: scenarios.pd.Ts: must be a finite number > 0 [s], got 0'),
    (_with('m_t = 2e-12 ', 'm_t = inf '),
     'bad.toml: plant.m_t: must be a finite number > 0 [kg], got inf'),
    (_with('q_e1 = 1.1988e15 ', 'q_e1 = -1.1988e15 '),
     'bad.toml: controller.nonlinear.q_e1: must be a finite number > 0 (the weight matrices must be positive definite), got -1198800000000000.0'),
    (_with('x_t = 3e-9 ', 'x_t = "high" '),
     "bad.toml: initial.x_t: must be a finite number [m], got 'high'"),
    (_with('A_H = 1.865e-19 ', 'A_H = true '),
     'bad.toml: plant.A_H: must be a finite number > 0 [J], got True'),
]


@pytest.mark.parametrize("text,message", BAD)
def test_bad_model_files(text, message):
    with pytest.raises(InputError) as info:
        parse_model(text, name="bad.toml")
    if message is None:
        assert str(info.value).startswith("bad.toml: not valid TOML (")
    else:
        assert str(info.value) == message
    assert "\n" not in str(info.value)


def test_thesis_model_loads():
    m = load_model()
    p = m.plant
    assert p.m_p == (3.75e-3,) * 3 and p.R_H == 1.3596e-70
    assert {n: s.controller for n, s in m.scenarios.items()} == {
        "linear": "linear", "nonlinear": "nonlinear", "pd": "pd", "combined-hgo": "nonlinear", "cascaded-ehgo": "nonlinear"}
    assert m.scenarios["combined-hgo"].observer == "combined" and m.scenarios["pd"].observer is None
    # merged options: the scenario's own integrator/dt/Ts over [simulation] and [firmware]
    assert m.scenarios["cascaded-ehgo"].options.dt == 2e-9 and m.scenarios["cascaded-ehgo"].Ts == 2e-13
    assert m.scenarios["combined-hgo"].options.integrator == "etd3" and m.scenarios["pd"].options.dt == 1e-9
    assert m.scenarios["linear"].options.rtol == 1e-7 and m.scenarios["pd"].options.rtol == 1e-6
    assert m.scenarios["linear"].options.integrator == "etd3"
    assert m.scenarios["combined-hgo"].options.rtol == 3e-8 and m.scenarios["pd"].options.integrator == "auto"
    assert m.scenarios["cascaded-ehgo"].options.integrator == "rk4"
    assert m.scenarios["pd"].Ts == m.firmware.Ts == 1e-9


def _subprocess_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "afmgen.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


BAD_INPUT = [
    (["simulate", "nonlinear", "--dt", "-1"], "argument --dt: must be a finite number > 0 (s), got '-1'"),
    (["simulate", "nonlinear", "--t-end", "abc"], "argument --t-end: must be a number > 0 (s), got 'abc'"),
    (["simulate", "nonlinear", "--integrator", "rk45"], "argument --integrator: invalid choice: 'rk45'"),
    (["simulate", "nonlinear", "--record-every", "0"], "argument --record-every: must be an integer >= 1, got '0'"),
    (["simulate", "hover"], "afmgen: scenario: must be one of linear, nonlinear, pd, combined-hgo, cascaded-ehgo, got 'hover'"),
    (["simulate", "pd", "--model", "no/such.toml"], "afmgen: such.toml: cannot read model file"),
    (["simulate", "pd", "--out", "run.csv"], "afmgen: --out: must end in .npz, got 'run.csv'"),
    (["simulate", "pd", "--out", "no/such/r.npz"], "afmgen: --out: folder 'no/such' does not exist"),
    (["simulate", "pd", "--t-end", "1e300"], "afmgen: --t-end/--dt: the number of steps must be below 2**62"),
    (["simulate", "pd", "--rtol", "0"], "afmgen: --rtol: must be a number in [1e-13, 1)"),
    (["simulate", "pd", "--rtol", "1e-20"], "afmgen: --rtol: must be a number in [1e-13, 1)"),
    (["simulate", "pd", "--rtol", "nan"], "afmgen: --rtol: must be a number in [1e-13, 1)"),
    (["simulate", "pd", "--atol=-1e-9"], "afmgen: --atol: must be a finite number >= 0 m"),
    (["simulate", "pd", "--integrator", "rk4", "--rtol", "1e-6"], "afmgen: --rtol: only with an adaptive integrator"),
    (["simulate", "pd", "--max-steps", "0"], "argument --max-steps: must be an integer >= 1, got '0'"),
    (["generate", "--out", "no/such/gen"], "afmgen: --out: folder 'no/such' does not exist"),
    # a negative number in e-notation is the option's value, refused by its range check
    (["simulate", "nonlinear", "--t-end", "-1e-3"], "afmgen: error: argument --t-end: must be a finite number > 0 (s), got '-1e-3'"),
    (["simulate", "nonlinear", "--dt", "-1e-9"], "afmgen: error: argument --dt: must be a finite number > 0 (s), got '-1e-9'"),
    (["simulate", "pd", "--atol", "-1E-9"], "afmgen: --atol: must be a finite number >= 0 m, got -1e-09"),
    (["simulate", "pd", "--rtol", "-.5"], "afmgen: --rtol: must be a number in [1e-13, 1)"),
    (["simulate", "pd", "--t-end", "-inf"], "afmgen: error: argument --t-end: must be a finite number > 0 (s), got '-inf'"),
]


@pytest.mark.parametrize("args,needle", BAD_INPUT)
def test_cli_bad_input_exit_2(args, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(args, capsys)
    assert code == 2, err
    assert needle in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing written


@pytest.mark.parametrize("args,needle", [BAD_INPUT[0], BAD_INPUT[4]])  # an argparse error, an InputError
def test_cli_bad_input_exit_2_in_a_fresh_process(args, needle, tmp_path):
    """The same contract through the real interpreter's exit: `python -m afmgen.cli`."""
    r = _subprocess_cli(*args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_cli_bad_model_file_exit_2(tmp_path, capsys):
    bad = tmp_path / "m.toml"
    bad.write_text(_with("k_t_star = 1.0 ", "k_t_star = -1.0 "))
    code, _, err = run_cli(["simulate", "nonlinear", "--model", bad, "--out", tmp_path / "o.npz"], capsys)
    assert code == 2
    assert err.strip() == "afmgen: m.toml: plant.k_t_star: must be a finite number > 0 [N/m], got -1.0"
    assert not (tmp_path / "o.npz").exists()


def test_cli_out_is_a_folder_exit_2(tmp_path, capsys):
    (tmp_path / "d.npz").mkdir()
    code, _, err = run_cli(["simulate", "pd", "--out", tmp_path / "d.npz"], capsys)
    assert code == 2 and "is a folder, not a file" in err and "Traceback" not in err


def test_undamped_model_is_refused_by_design(tmp_path, capsys):
    """c_t = c_p = 0 makes the Lyapunov equation (4.9) singular: one line, exit 2."""
    m = tmp_path / "undamped.toml"
    m.write_text(_with("c_t = 7e-9 ", "c_t = 0.0 ").replace("c_p = 150.0 ", "c_p = 0.0 ", 1))
    code, _, err = run_cli(["simulate", "nonlinear", "--model", m, "--t-end", "1e-6"], capsys)
    assert code == 2, err
    assert err.startswith("afmgen: design: Lyapunov equation is singular")
    assert len(err.strip().splitlines()) == 1


def test_cli_simulate_summary_and_npz(tmp_path, capsys):
    out = tmp_path / "r.npz"
    code, stdout, err = run_cli(["simulate", "nonlinear", "--t-end", "1e-4", "--record-every", "1000", "--integrator",
                                 "rk4", "--out", out], capsys)
    assert code == 0, err
    assert "steps 100000" in stdout and "peak |u| [V]" in stdout
    data = np.load(out)
    assert data["t"][-1] == pytest.approx(1e-4)


def test_cli_fault_exit_3(tmp_path, capsys):
    """A tip thrown at the sample (5 m/s from 1 nm above z_b) reaches contact_gap after
    0.5 ns: exit code 3 with one line naming the time and the state. dopri54 at rtol
    1e-10 puts the contact at 5.0070e-10 s; the default (etd3) stops at its first step end
    past the contact, within 2e-12 s of it, rk4 at 1e-12 s at step 501. (A start at rest 0.25 nm above z_b, which rk4 at
    its 1e-9 s default reported as a jump-to-contact at 5.4e-7 s, recovers when integrated to
    tolerance.)"""
    m = tmp_path / "contact.toml"
    m.write_text(_with("x_t = 3e-9 ", "x_t = [3e-9, 3e-9, 1e-9] ").replace("v_t = 0.0 ", "v_t = [0.0, 0.0, -5.0] "))
    out = tmp_path / "f.npz"
    code, _, err = run_cli(["simulate", "nonlinear", "--model", m, "--t-end", "1e-6", "--out", out], capsys)
    assert code == 3 and "jump-to-contact" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    t_fault = float(err.split("at t = ")[1].split(" s")[0])
    assert abs(t_fault - 5.007e-10) < 2e-12
    code, _, err = run_cli(["simulate", "nonlinear", "--model", m, "--t-end", "1e-6", "--integrator", "rk4", "--dt",
                            "1e-12", "--record-every", "100"], capsys)
    assert code == 3 and "at t = 5.01e-10 s (step 501)" in err


def test_cli_adaptive_budget_exit_3(tmp_path, capsys):
    """An exhausted step budget stops the run with exit code 3 and one line naming the
    time and the state (the non-finite trials: tests/test_adaptive.py)."""
    code, _, err = run_cli(["simulate", "nonlinear", "--t-end", "1e-4", "--max-steps", "100"], capsys)
    assert code == 3 and "step budget exhausted" in err and "at t = " in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_binary_model_file_exit_2(tmp_path, capsys):
    bad = tmp_path / "bin.toml"
    bad.write_bytes(b"\xff\xfe\x00garbage")
    code, _, err = run_cli(["simulate", "pd", "--model", bad], capsys)
    assert code == 2 and err.strip() == "afmgen: bin.toml: not a UTF-8 text file"


def test_generate_with_a_bad_model_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "m.toml"
    bad.write_text(_with("rho = 1.2 ", "rho = 0.5 "))
    out = tmp_path / "gen"
    code, _, err = run_cli(["generate", "--model", bad, "--out", out], capsys)
    assert code == 2 and "observer.cascaded.rho: must be a finite number > 1" in err
    assert not out.exists()


def _numeric_options():
    """(command, option) of every option of every command that takes one value."""
    from afmgen.cli import _COMMANDS, _parser

    sub = next(a for a in _parser()._actions if a.dest == "command")
    for name in _COMMANDS:
        for action in sub.choices[name]._actions:
            if action.option_strings and action.nargs is None and action.type is not None:
                yield name, action.option_strings[0]


@pytest.mark.parametrize("command, option", list(_numeric_options()))
def test_negative_e_notation_is_a_value_for_every_command(command, option, capsys):
    """`--opt -1e-3` hands -1e-3 to the option (its own check then speaks), in every
    command; argparse by itself reads it as an unknown option ("expected one argument")."""
    from afmgen.cli import _parser

    positional = {"simulate": ["pd"], "scan": ["pd"], "fmu": ["pd"], "plot": ["run.npz"], "sweep": ["s.toml"]}
    argv = [command, *positional.get(command, []), option, "-1e-3"]
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        err = capsys.readouterr().err
        assert exc.code == 2
        assert "expected one argument" not in err and f"argument {option}: " in err, err
    else:
        assert getattr(args, option.lstrip("-").replace("-", "_")) == -1e-3


def test_negative_numbers_and_options_told_apart():
    from afmgen.cli import _parser

    args = _parser().parse_args(["simulate", "pd", "--rtol", "-2.5E+3", "--atol=-1e-9", "--quiet"])
    assert (args.rtol, args.atol, args.quiet) == (-2.5e3, -1e-9, True)
    args = _parser().parse_args(["plot", "r.npz", "--window", "-1e-3,2e-3"])
    assert args.window == "-1e-3,2e-3"
    with pytest.raises(SystemExit):  # -e is not a number: an unknown option still is one
        _parser().parse_args(["simulate", "pd", "-e"])


@pytest.mark.parametrize("amplitude, tail", [
    (5000.0, ": given in nm? 5000 nm = 5e-06 m"),
    (0.5, ": given in um? 0.5 um = 5e-07 m"),
    (1e-4, "(amplitude_x must be below 1.667e-05 m); use a smaller amplitude_x or a larger amplifier.u_max"),
])
def test_raster_amplitude_no_line_period_can_drive(amplitude, tail):
    """k_p A / T > amplifier.u_max: no line period helps (T u_max / k_p = 10 * 10 / 6e6 m
    is the largest amplitude); a whole-number amplitude gets the unit it was likely meant in."""
    from afmgen.modelfile import with_changes
    from afmgen.run.request import check_raster_voltage

    variant = with_changes(load_model(), {("reference", "raster", "amplitude_x"): amplitude}, "wide")
    with pytest.raises(InputError) as info:
        check_raster_voltage(variant)
    msg = str(info.value)
    assert msg.startswith(f"reference.raster: amplitude_x = {amplitude:g} m is beyond what the amplifier can drive")
    assert f"needs k_p A/T = {6e6 * amplitude / 10:.4g} V" in msg
    assert msg.endswith(tail) and "inf" not in msg and "\n" not in msg


def test_raster_too_fast_still_names_the_shortest_line_period():
    """An amplitude the amplifier can hold, scanned too fast: the shortest line period,
    4 A c_p / (T u_max - k_p A) = 4 * 5e-7 * 150 / (100 - 3) s."""
    from afmgen.modelfile import with_changes
    from afmgen.run.request import check_raster_voltage

    variant = with_changes(load_model(), {("reference", "raster", "amplitude_x"): 5e-7,
                                          ("reference", "raster", "line_period"): 2e-6}, "fast")
    with pytest.raises(InputError) as info:
        check_raster_voltage(variant)
    assert str(info.value).endswith(f"use line_period >= {4 * 5e-7 * 150 / (100 - 3):.3g} s or a smaller amplitude_x")


MODELS = DEFAULT_MODEL.parent.parent / "tests" / "models"


@pytest.mark.parametrize("model_file, flags, code", [("verify_undamped", (), 1), ("verify_eps_high", ("--strict",), 1),
                                                     ("verify_eps_high", (), 0)])
def test_verify_quiet_says_one_line_when_it_fails(tmp_path, capsys, model_file, flags, code):
    """`verify --quiet` prints nothing when it passes and one line on stderr naming the
    conditions behind exit 1 (those of verify.json's failing lists that count) and the report."""
    import json

    out = tmp_path / "v"
    got, stdout, err = run_cli(["verify", "--model", MODELS / f"{model_file}.toml", "--out", out, "--grid", "41",
                                "--quiet", *flags], capsys)
    assert got == code, err
    assert stdout == ""
    if code == 0:
        assert err == ""
        return
    failing = json.loads((out / "verify.json").read_text())["failing"]
    kind = "sufficient-only" if flags else "necessary"
    ids = failing[kind]
    assert err == f"afmgen: verify: {len(ids)} {kind} conditions fail ({', '.join(ids)}); report: {out / 'report.md'}\n"


def test_simulate_out_says_what_it_wrote(tmp_path, capsys):
    out = tmp_path / "r.npz"
    code, stdout, err = run_cli(["simulate", "pd", "--t-end", "1e-5", "--integrator", "rk4", "--record-every", "1000",
                                 "--out", out, "--quiet"], capsys)
    assert code == 0, err
    assert stdout == f"wrote {out} (11 rows)\n" and len(np.load(out)["t"]) == 11  # t = 0, 1 us, ..., 10 us


def test_simulate_out_of_a_faulted_run_says_what_it_wrote(tmp_path, capsys):
    """The rows up to a fault are written and said so on stdout; stderr keeps its one line."""
    m = tmp_path / "contact.toml"
    m.write_text(_with("x_t = 3e-9 ", "x_t = [3e-9, 3e-9, 1e-9] ").replace("v_t = 0.0 ", "v_t = [0.0, 0.0, -5.0] "))
    out = tmp_path / "f.npz"
    code, stdout, err = run_cli(["simulate", "nonlinear", "--model", m, "--t-end", "1e-6", "--integrator", "rk4",
                                 "--dt", "1e-12", "--record-every", "100", "--out", out, "--quiet"], capsys)
    assert code == 3 and len(err.strip().splitlines()) == 1 and "jump-to-contact" in err
    rows = len(np.load(out)["t"])
    assert rows == 6 and stdout == f"wrote {out} ({rows} rows, up to the fault)\n"  # steps 0, 100, ..., 500 (fault at 501)


def test_afmgen_alone_prints_the_usage_line():
    """`afmgen` without a command: the usage line (naming every command) and what is
    missing, exit 2, through the real interpreter's exit."""
    from afmgen.cli import _COMMANDS

    r = _subprocess_cli()
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == (f"usage: afmgen [-h] [--version] {{{','.join(_COMMANDS)}}} ...\n"
                        "afmgen: error: a command is required (afmgen --help says what each does)\n")


@pytest.mark.parametrize("args, message", [
    ([], "afmgen: --kind: required, one of controller, plant, closed-loop\n"),
    (["--kind", "observer"], "afmgen: --kind: must be one of controller, plant, closed-loop, got 'observer'\n"),
])
def test_fmu_kind_names_its_choices(args, message, tmp_path, capsys):
    code, _, err = run_cli(["fmu", "pd", "--out", tmp_path / "f", *args], capsys)
    assert code == 2 and err == message
    assert not (tmp_path / "f").exists()


def test_fmu_kind_choices_in_help_are_the_exporters(capsys, monkeypatch):
    from afmgen.cli.fmu import KINDS
    from afmgen.fmu import KINDS as EXPORTED

    monkeypatch.setenv("COLUMNS", "200")  # help on unwrapped lines
    assert KINDS == EXPORTED
    code, out, _ = run_cli(["fmu", "--help"], capsys)
    assert code == 0 and "--kind {controller,plant,closed-loop}" in out and "required: what the FMU holds" in out
