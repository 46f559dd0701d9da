"""One table of bad or unsafe inputs across the commands: each gives its documented exit
code (2: bad input or unsafe design), one line on stderr naming the key or argument and
the constraint, no traceback, and nothing written in the output folder."""

import re

import pytest
from conftest import ROOT, run_cli

TEXT = (ROOT / "models" / "thesis.toml").read_text()
UNWRITABLE = "/proc/afmgen-out"  # a folder nobody can create


def _model(*edits):
    text = TEXT
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


FAST_SCAN = _model(("amplitude_x = 5e-9 ", "amplitude_x = 5e-7 "), ("line_period = 1e-3 ", "line_period = 2e-6 "))
SLOW_FIRMWARE = _model(("\nTs = 1e-9 ", "\nTs = 1e-6 "))
SOFT = _model(("k_t_star = 1.0 ", "k_t_star = 0.02 "))
SOFTEST = _model(("k_t_star = 1.0 ", "k_t_star = 0.001 "))  # every scenario's loop unstable

# (case, model text or None for the thesis file, arguments with {out} and {model}, exit code, stderr pattern)
CASES = [
    ("too-fast scan", FAST_SCAN, ["simulate", "linear", "--reference", "raster", "--out", "{out}/r.npz"], 2,
     r"reference\.raster: line_period = 2e-06 s with amplitude_x = 5e-07 m needs at least 15\.3 V on x .* beyond "
     r"amplifier\.u_max = 10 V; use line_period >= 3\.09e-06 s"),
    ("too-fast scan, sampled", FAST_SCAN, ["simulate", "nonlinear", "--sampled", "--reference", "raster",
                                           "--out", "{out}/r.npz"], 2, r"reference\.raster: .* needs at least 15\.3 V"),
    ("unstable Ts at generate", SLOW_FIRMWARE, ["generate", "--out", "{out}/gen", "linear"], 2,
     r"generate: linear: the sampled loop at Ts = 1e-06 s is unstable \(spectral radius 102\.7; its growing mode: .*\); "
     r"the continuous law sampled at Ts: the largest stable Ts is 7\.48e-09 s .*; use --force"),
    ("unstable Ts in the loop", SLOW_FIRMWARE, ["simulate", "linear", "--sampled", "--out", "{out}/r.npz"], 2,
     r"build: linear: the sampled loop at Ts = 1e-06 s is unstable .* largest stable Ts is 7\.48e-09 s"),
    ("soft cantilever at generate", SOFT, ["generate", "--out", "{out}/gen", "nonlinear"], 2,
     r"generate: nonlinear: the continuous closed loop is unstable \(spectral abscissa 1\.355e\+06 1/s; its growing "
     r"mode: .* on [xyz]( and [xyz])*\); the composite design of \[controller\.nonlinear\] does not stabilise this plant at "
     r"plant\.epsilon = 0\.1: .*; change the plant's cantilever \(plant\.k_t_star\) or the weights of "
     r"\[controller\.nonlinear\]; use --force"),
    ("soft cantilever at simulate", SOFT, ["simulate", "linear", "--out", "{out}/r.npz"], 2,
     r"build: linear: the continuous closed loop is unstable \(spectral abscissa 7\.299e\+05 1/s; its growing mode: "
     r"[^;]*\); the composite design of \[controller\.linear\]"),
    ("tip radius in nm", _model(("r_t = 150e-9 ", "r_t = 150 ")), ["simulate", "pd", "--out", "{out}/r.npz"], 2,
     r"plant\.r_t: 150 m is outside the plausible tip radius in \(0, 1e-05\] m: given in nm\? 150 nm = 1\.5e-07 m"),
    ("initial tip position in nm", _model(("x_t = 3e-9 ", "x_t = 3 ")), ["generate", "--out", "{out}/gen"], 2,
     r"initial\.x_t: \|x_t\| = 3 m is outside simulation\.state_bound = 0\.001 m: given in nm\? 3 nm = 3e-09 m"),
    ("z_b below contact", _model(("A_H = 1.865e-19 ", "A_H = 0.1865 ")), ["verify", "--out", "{out}/v"], 2,
     r"plant\.A_H, plant\.R_H: z_b = .* is not above simulation\.contact_gap = 2e-10 m"),
    ("slew limit without bandwidth", _model(("# bandwidth = 1e5 ", "slew_rate = 1e6 #")),
     ["simulate", "linear", "--out", "{out}/r.npz"], 2, r"amplifier\.slew_rate: needs amplifier\.bandwidth"),
    ("amplifier range in mV", _model(("\nu_max = 10.0                 # V       output", "\nu_max = 1e5 # V output")),
     ["report", "--out", "{out}/rep", "--quick"], 2, r"amplifier\.u_max: 100000 V is outside the plausible .*: given in mV\?"),
    ("noise on a channel not measured", None, ["simulate", "cascaded-ehgo", "--sampled", "--noise", "x_t=1e-12",
                                               "--out", "{out}/r.npz"], 2,
     r"--noise: 'x_t' is not measured by this scenario \(measured: x_p\)"),
    ("ADC of 40 bits", None, ["simulate", "linear", "--sampled", "--adc", "40,1e-7", "--out", "{out}/r.npz"], 2,
     r"argument --adc: must be BITS,RANGE with BITS in \[1, 30\]"),
    ("delay beyond the driver's line", None, ["simulate", "linear", "--sampled", "--delay", "65",
                                              "--out", "{out}/r.npz"], 2,
     r"--delay: must be an integer number of samples in \[0, 64\], got 65"),
    ("sampled option without --sampled", None, ["simulate", "linear", "--delay", "1", "--out", "{out}/r.npz"], 2,
     r"--delay: applies to a sampled-data run only \(add --sampled\)"),
    ("forced observer run, unsafe saturation source", SOFT, ["simulate", "combined-hgo", "--force", "--t-end", "1e-5",
                                                             "--out", "{out}/r.npz"], 2,
     r"output_feedback\.saturation_source: .* of the nonlinear run, which cannot run: nonlinear: the continuous "
     r"closed loop is unstable .* \(--force does not apply to it\)"),
    ("amplifier too slow for pd", _model(("# bandwidth = 1e5 ", "bandwidth = 1e5 #")), ["generate", "--out", "{out}/gen", "pd"], 2,
     r"generate: pd: the continuous closed loop is unstable \(spectral abscissa .* 1/s; its growing mode: .*\); the "
     r"amplifier's lag is the cause \(amplifier\.bandwidth = 100000 Hz; .*\); the continuous loop is stable from "
     r"amplifier\.bandwidth = 1\.91e\+05 Hz \(1\.91 times it, searched to 2 %; .*\); use --force"),
    ("unwritable folder: simulate", None, ["simulate", "linear", "--out", UNWRITABLE + "/r.npz"], 2, r"--out: "),
    ("unwritable folder: generate", None, ["generate", "--out", UNWRITABLE], 2, r"--out: "),
    ("unwritable folder: verify", None, ["verify", "--out", UNWRITABLE], 2, r"--out: "),
    ("unwritable folder: figures", None, ["figures", "--out", UNWRITABLE], 2, r"--out: "),
    ("unwritable folder: report", None, ["report", "--out", UNWRITABLE], 2, r"--out: "),
    ("unwritable folder: bench", None, ["bench", "--out", UNWRITABLE], 2, r"--out: "),
    # command line and API
    ("negative --t-end in e-notation", None, ["simulate", "nonlinear", "--t-end", "-1e-3", "--out", "{out}/r.npz"], 2,
     r"^afmgen: error: argument --t-end: must be a finite number > 0 \(s\), got '-1e-3'$"),
    ("negative --dt in e-notation", None, ["simulate", "nonlinear", "--dt", "-1e-9", "--out", "{out}/r.npz"], 2,
     r"^afmgen: error: argument --dt: must be a finite number > 0 \(s\), got '-1e-9'$"),
    ("negative --size in e-notation", None, ["scan", "pd", "--sample", "step", "--size", "-1e-6", "--pixels", "8",
                                             "--line-rate", "1e3", "--out", "{out}/scan"], 2,
     r"argument --size: must be X\[,Y\], finite numbers > 0 in m, got '-1e-6'"),
    ("raster amplitude in nm", _model(("amplitude_x = 5e-9 ", "amplitude_x = 5 ")),
     ["simulate", "nonlinear", "--reference", "raster", "--out", "{out}/r.npz"], 2,
     r"reference\.raster: amplitude_x = 5 m is beyond what the amplifier can drive on x at any line_period: holding "
     r"x_p = amplitude_x alone needs k_p A/T = 3e\+06 V, amplifier\.u_max = 10 V \(amplitude_x must be below "
     r"1\.667e-05 m\): given in nm\? 5 nm = 5e-09 m$"),
    ("raster amplitude beyond the amplifier", _model(("amplitude_x = 5e-9 ", "amplitude_x = 2e-5 ")),
     ["simulate", "nonlinear", "--sampled", "--reference", "raster", "--out", "{out}/r.npz"], 2,
     r"amplitude_x = 2e-05 m is beyond what the amplifier can drive .* needs k_p A/T = 12 V, .* must be below "
     r"1\.667e-05 m\); use a smaller amplitude_x or a larger amplifier\.u_max$"),
    ("fmu without --kind", None, ["fmu", "pd", "--out", "{out}/fmu"], 2,
     r"^afmgen: --kind: required, one of controller, plant, closed-loop$"),
    ("fmu of an unknown kind", None, ["fmu", "pd", "--kind", "observer", "--out", "{out}/fmu"], 2,
     r"^afmgen: --kind: must be one of controller, plant, closed-loop, got 'observer'$"),
    # imaging
    ("scan frame given in nm", None, ["scan", "nonlinear", "--sample", "step", "--size", "40", "--pixels", "16",
                                      "--line-rate", "200", "--out", "{out}/s"], 2,
     r"^afmgen: --size: the frame 40 m x 40 m is outside the sample \(4e-08 m x 4e-08 m\): given in nm\? 40 nm = 4e-08 m$"),
    ("scan frame beyond the default sample", None, ["scan", "nonlinear", "--sample", "step:height=6.7e-10", "--size", "6e-8,2e-8",
                                                    "--pixels", "16", "--line-rate", "200", "--out", "{out}/s"], 2,
     r"^afmgen: --size: the frame 6e-08 m x 2e-08 m is outside the sample \(4e-08 m x 4e-08 m\): enlarge the sample: "
     r"--sample step:height=6\.7e-10,size=6e-08,4e-08,points=301,201 \(the same 2e-10 m grid\)$"),
    ("scan sample size of three numbers", None, ["scan", "nonlinear", "--sample", "step:size=2e-7,1e-7,3", "--size", "4e-8",
                                                 "--pixels", "16", "--line-rate", "200", "--out", "{out}/s"], 2,
     r"^afmgen: --sample: expected KIND:key=value,\.\.\. \(size=X,Y and points=NX,NY take two\), got 'step:size=2e-7,1e-7,3'$"),
    ("scan sample points not integers", None, ["scan", "nonlinear", "--sample", "step:points=[201,100.5]", "--size", "4e-8",
                                               "--pixels", "16", "--line-rate", "200", "--out", "{out}/s"], 2,
     r"^afmgen: --sample: points must be an integer, got '100\.5'$"),
    ("scan 10 nm particle: tip starts in contact", None, ["scan", "nonlinear", "--sample", "particle:radius=5e-9", "--size", "4e-8",
                                                           "--pixels", "16,4", "--line-rate", "200", "--dt", "1e-8",
                                                           "--out", "{out}/s"], 2,
     r"^afmgen: --sample: the tip-dilated surface is 9\.5e-09 m high where the tip starts \(x = 3e-09 m, y = -1\.2e-08 m "
     r"from the frame's centre\), within simulation\.contact_gap = 2e-10 m of the tip's starting height z_b \+ "
     r"initial\.x_t\[z\] = 4\.7e-09 m: the tip would start in contact; use a lower feature or move it away from the start"),
    # sweep
    ("sweep --axis without --plot", None, ["sweep", str(ROOT / "examples" / "sweep_small.toml"), "--out", "{out}/s",
                                           "--axis", "z"], 2,
     r"^afmgen: --axis: chooses what the figures show; add --plot, or draw them later with `afmgen plot OUT --axis AXIS`$"),
    ("sweep --axis not an axis", None, ["sweep", str(ROOT / "examples" / "sweep_small.toml"), "--out", "{out}/s",
                                        "--plot", "--axis", "w"], 2,
     r"argument --axis: invalid choice: 'w' \(choose from 'x', 'y', 'z', 'max'\)"),
    ("plot --axis of a saved run", None, ["plot", "{out}/run.npz", "--axis", "z"], 2,
     r"^afmgen: --axis: applies to a sweep's folder \(`afmgen sweep --out DIR`\), not to a saved run$"),
    # report
    ("report with no stable scenario", SOFTEST, ["report", "--quick", "--out", "{out}/rep"], 2,
     r"model\.toml: report: no scenario can run: linear: the continuous closed loop is unstable \(spectral abscissa "
     r"[0-9.e+]+ 1/s; its growing mode: [^)]+\); .*; nonlinear: .*; pd: .*; combined-hgo: .*; cascaded-ehgo: .*; fix the model file \(its \[plant\]"),
]


@pytest.mark.parametrize("case, text, args, code, pattern", CASES, ids=[c[0] for c in CASES])
def test_bad_input(tmp_path, capsys, case, text, args, code, pattern):
    out = tmp_path / "out"
    out.mkdir()
    argv = [a.format(out=out) for a in args]
    if text is not None:
        model = tmp_path / "model.toml"
        model.write_text(text)
        argv += ["--model", str(model)]
    got, _, err = run_cli(argv, capsys)
    assert got == code, err
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert re.search(pattern, err), err
    assert list(out.iterdir()) == []  # nothing written

