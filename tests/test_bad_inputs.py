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
     r"generate: linear: the sampled loop at Ts = 1e-06 s is unstable \(spectral radius 102\.7\); the largest stable "
     r"Ts is 7\.48e-09 s; use --force"),
    ("unstable Ts in the loop", SLOW_FIRMWARE, ["simulate", "linear", "--sampled", "--out", "{out}/r.npz"], 2,
     r"build: linear: the sampled loop at Ts = 1e-06 s is unstable .* largest stable Ts is 7\.48e-09 s"),
    ("soft cantilever at generate", SOFT, ["generate", "--out", "{out}/gen", "nonlinear"], 2,
     r"generate: nonlinear: the linearised closed loop is unstable \(spectral abscissa 1\.355e\+06 1/s\)"),
    ("soft cantilever at simulate", SOFT, ["simulate", "linear", "--out", "{out}/r.npz"], 2,
     r"build: linear: the linearised closed loop is unstable \(spectral abscissa 7\.299e\+05 1/s\)"),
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
    ("unwritable folder: simulate", None, ["simulate", "linear", "--out", UNWRITABLE + "/r.npz"], 2, r"--out: "),
    ("unwritable folder: generate", None, ["generate", "--out", UNWRITABLE], 2, r"--out: "),
    ("unwritable folder: verify", None, ["verify", "--out", UNWRITABLE], 2, r"--out: "),
    ("unwritable folder: figures", None, ["figures", "--out", UNWRITABLE], 2, r"--out: "),
    ("unwritable folder: report", None, ["report", "--out", UNWRITABLE], 2, r"--out: "),
    ("unwritable folder: bench", None, ["bench", "--out", UNWRITABLE], 2, r"--out: "),
    # report
    ("report with no stable scenario", SOFTEST, ["report", "--quick", "--out", "{out}/rep"], 2,
     r"model\.toml: report: no scenario can run: linear: the linearised closed loop is unstable \(spectral abscissa "
     r"[0-9.e+]+ 1/s\); nonlinear: .*; pd: .*; combined-hgo: .*; cascaded-ehgo: .*; fix the model file \(its \[plant\]"),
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

